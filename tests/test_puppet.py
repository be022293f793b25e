"""The simulated puppet scene (a start of the puppet issue): builds and steps without GL, keypoints follow
the body, commands are validated."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from rolnn.control import Diverged
from rolnn.systems.puppet.scene import DIRECTIONS, Puppet, command, speed_profile


@pytest.fixture(scope="module")
def puppet() -> Puppet:
    return Puppet()


def test_scene_builds_and_settles(puppet):
    m = puppet.mj_model
    assert (m.nq, m.nv, m.nu) == (43, 33, 3)
    assert puppet.n == 351
    q0, v0 = puppet.initial_state()
    d = mujoco.MjData(m)
    d.qpos[:] = q0
    mujoco.mj_forward(m, d)
    kp = puppet.keypoints(d)
    assert kp.shape == (117, 3)
    assert 0.6 < kp[:, 2].min() < kp[:, 2].max() < puppet.params.bar_height  # hangs below the bar
    # settled: a few more steps with the bar held barely move it
    for _ in range(50):
        mujoco.mj_step(m, d)
    assert np.abs(puppet.keypoints(d) - kp).max() < 2e-3


def test_keypoints_follow_the_body_and_velocities_match(puppet):
    traj = puppet.simulate(command(0, 1), duration=1.0, record_every=1)
    assert traj.q.shape == (500, 351) and traj.tau.shape == (500, 3)
    moved = np.linalg.norm((traj.q[-1] - traj.q[0]).reshape(117, 3), axis=1)
    assert moved.mean() > 5e-3  # the command moves the puppet
    fd = (traj.q[2:] - traj.q[:-2]) / (2 * puppet.params.timestep)
    np.testing.assert_allclose(fd, traj.qd[1:-1], atol=0.05 * np.abs(traj.qd).max() + 1e-6)
    np.testing.assert_allclose(traj.tau[250], speed_profile(1, np.array([traj.t[250]]))[0] * DIRECTIONS[0])


def test_bad_commands_raise(puppet):
    with pytest.raises(ValueError, match="shape \\(3,\\)"):
        puppet.simulate(lambda t, q, qd: np.zeros(2), duration=0.01)
    with pytest.raises(Diverged, match="non-finite force"):
        puppet.simulate(lambda t, q, qd: np.full(3, np.nan), duration=0.01)
    with pytest.raises(ValueError, match="duration"):
        puppet.simulate(lambda t, q, qd: np.zeros(3), duration=-1.0)
    with pytest.raises(ValueError, match="0..5"):
        speed_profile(6, np.zeros(2))


def test_puppet_dataset_recording_and_interpolation(tmp_path):
    from rolnn.systems.puppet.data import generate_puppet_dataset

    ds = generate_puppet_dataset(duration=2.0, combos=[(0, 1), (2, 3)], directory=tmp_path, progress=False)
    assert ds.q_rec.shape == (2, 8, 351) and ds.u_rec.shape == (2, 8, 3)
    assert ds.q_native.shape == (2, 200, 351) and ds.q_native.dtype == np.float32
    np.testing.assert_allclose(ds.t_rec[1] - ds.t_rec[0], 0.25)  # the camera's 4 Hz
    q, qd, u = ds.interpolate(ds.t_rec[:-1])
    np.testing.assert_allclose(q, ds.q_rec[:, :-1], atol=1e-12)  # the interpolant passes through the frames
    np.testing.assert_allclose(qd, ds.qd_rec[:, :-1], atol=1e-9)  # with the recorded velocities
    tt = np.arange(0.0, ds.t_rec[-1], 1e-3)
    qi, qdi, ui = ds.interpolate(tt)
    np.testing.assert_allclose(np.gradient(qi, 1e-3, axis=1)[:, 5:-5], qdi[:, 5:-5], atol=2e-3)
    assert ui.shape == (2, tt.size, 3)
    again = generate_puppet_dataset(duration=2.0, combos=[(0, 1), (2, 3)], directory=tmp_path, progress=False)
    np.testing.assert_array_equal(again.q_rec, ds.q_rec)
    with pytest.raises(ValueError, match="times must lie"):
        ds.interpolate(np.array([5.0]))


def test_puppet_training_windows(tmp_path):
    from rolnn.systems.puppet.data import generate_puppet_dataset
    from rolnn.systems.puppet.training import make_puppet_windows

    ds = generate_puppet_dataset(duration=2.0, combos=[(0, 1), (1, 4)], directory=tmp_path, progress=False)
    w = make_puppet_windows(ds, n_windows=20, horizon=5)
    assert w.q.shape == (20, 6, 351) and w.qd.shape == (20, 6, 351) and w.tau.shape == (20, 5, 3)
    run, start = w.source[0]
    q, _, u = ds.interpolate(np.array([start * 1e-3]), runs=np.array([run]))
    np.testing.assert_allclose(w.q[0, 0].numpy(), q[0, 0], atol=1e-3)  # float32 windows, ms-rounded start


@pytest.mark.parametrize("observe_bar", [False, True])
def test_observed_velocities_are_mujocos_site_velocities(observe_bar):
    """observe() moves each site's body velocity to the site for all sites at once: the numbers of
    mj_objectVelocity (world frame) site by site, on a moving state (with and without the bar points)."""
    p = Puppet(observe_bar=observe_bar)
    m = p.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = p.initial_state()[0]
    d.qvel[:] = 0.5 * np.random.default_rng(0).standard_normal(m.nv)
    mujoco.mj_forward(m, d)
    q, qd = p.observe(d)
    ref, res = np.empty(p.n), np.empty(6)
    for i, sid in enumerate(p._site_ids):
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, int(sid), res, 0)
        ref[3 * i:3 * i + 3] = res[3:]
    assert np.abs(ref).max() > 0.1
    np.testing.assert_allclose(qd, ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(q, d.site_xpos[p._site_ids].reshape(-1))
