"""A third system that only uses the public API (rolnn/examples/toy2link/: a 2-link pendulum observed in R^4)
through the whole pipeline: the System protocol, its physics, a data set, RO-LNN training, latent control and the
training command line, with no change to rolnn."""

from __future__ import annotations

import inspect
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import rolnn.__main__
from rolnn import systems
from rolnn.control import PD, ConstantReference, LatentPDPlus, make_controller
from rolnn.core.latent import LatentTerms
from rolnn.core.model import ROLNN
from rolnn.core.training import TrainSettings, make_windows, train
from rolnn.evaluation import energy_balance
from rolnn.examples.toy2link import ToyDataset, ToyPendulum, ToyScale, generate_dataset
from rolnn.examples.toy2link.training import TOY_MODEL, toy_settings, train_cli
from rolnn.systems.base import System, Trajectory

EPS = 1e-6
SCALE = ToyScale()


@pytest.fixture(scope="module")
def toy() -> ToyPendulum:
    return ToyPendulum()


@pytest.fixture(scope="module")
def dataset(toy: ToyPendulum) -> ToyDataset:
    """The toy data of SCALE (2 unforced and 4 PD regulation runs of 0.5 s), fixed seed."""
    return generate_dataset(toy, SCALE, seed=0)


@pytest.fixture(scope="module")
def trained(dataset: ToyDataset, tmp_path_factory: pytest.TempPathFactory) -> tuple[ROLNN, list[dict], Path]:
    """An RO-LNN (4, 3, 2) trained for a few epochs on the toy windows (float32: train() builds its model so)."""
    s = toy_settings(SCALE)
    windows = make_windows(dataset, s.n_windows, s.horizon, seed=s.seed)
    out = tmp_path_factory.mktemp("toy_run")
    model, log = train(windows, out, s, TOY_MODEL, progress=False, system={"name": "toy"})
    return model, log, out


def _state(toy: ToyPendulum, p: tuple[float, float], pd: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    return toy.from_phys(np.array(p), np.array(pd))


# ----------------------------------------------------------------------------- the system
def test_toy_is_a_system(toy: ToyPendulum) -> None:
    """The protocol's attributes and methods, a simulate that takes its call, and a default state on the manifold."""
    assert isinstance(toy, System)
    assert (toy.n, toy.m) == (4, 4)
    inspect.signature(toy.simulate).bind(None, 1.0, initial=None)
    y0, yd0 = toy.initial_state()
    assert y0.shape == yd0.shape == (4,)
    np.testing.assert_allclose(toy.h(toy.to_phys(y0, yd0)[0]), y0, atol=1e-15)
    with pytest.raises(ValueError, match="observed manifold"):
        toy.simulate(None, 0.01, initial=(y0 + np.r_[0.0, 0.0, 0.1, 0.0], yd0))


def test_observation_derivatives_against_finite_differences(toy: ToyPendulum, rng: np.random.Generator) -> None:
    """dh and d2h, which give the observed velocities and accelerations, are those of h (central differences)."""
    for _ in range(5):
        p, v, w = rng.uniform(-1.5, 1.5, 2), rng.standard_normal(2), rng.standard_normal(2)
        fd = np.stack([(toy.h(p + EPS * e) - toy.h(p - EPS * e)) / (2 * EPS) for e in np.eye(2)], axis=-1)
        np.testing.assert_allclose(toy.dh(p), fd, atol=1e-9)
        dj = (toy.dh(p + EPS * w) - toy.dh(p - EPS * w)) / (2 * EPS)
        np.testing.assert_allclose(toy.d2h(p, v, w), dj @ v, atol=1e-8)
        np.testing.assert_allclose(toy.d2h(p, v, w), toy.d2h(p, w, v), atol=1e-15)


def test_unforced_energy_is_conserved_without_damping() -> None:
    """Without damping E = pd^T M pd / 2 + V is constant. RK4's energy error over the run is O((omega dt)^4) with
    omega ~ sqrt(g / l) ~ 5 rad/s, ~1e-9 of the energy swing (measured: 3e-10); a 1 % error in one Coriolis term
    drifts by 1e-3, a wrong M, C or g by O(1). Tolerance 1e-8 of the potential's range over the run."""
    toy = ToyPendulum(damping=0.0)
    traj = toy.simulate(None, 2.0, initial=_state(toy, (1.0, -0.8), (1.0, 2.0)))
    energy = toy.energy(traj.q, traj.qd)
    swing = float(np.ptp(toy.potential_phys(traj.q_aug)))
    assert swing > 1.0  # a large motion: 5 J traded between kinetic and potential energy
    assert np.abs(energy - energy[0]).max() < 1e-8 * swing


def test_energy_balance_with_damping_and_observed_force(toy: ToyPendulum) -> None:
    """With damping and a PD in y-coordinates, applied as dh^T tau: E(t) - E(0) = work - dissipated
    (rolnn.evaluation.energy_balance, written for the pendulum, takes the toy as it is); the dissipation's
    trapezoid rule leaves O(dt^2), ~2e-6 of the run's energy scale, hence 1e-5 as for the pendulum."""
    ctrl = PD(np.full(4, 20.0), np.full(4, 3.0), ConstantReference(_state(toy, (0.3, 0.2), (0.0, 0.0))[0]))
    traj = toy.simulate(ctrl, 1.0, initial=_state(toy, (1.0, -0.8), (1.0, 2.0)))
    bal = energy_balance(toy, traj)
    assert np.abs(bal["work"]).max() > 0.5 and bal["dissipated"][-1] > 0.1  # both visibly move the energy
    assert bal["defect"] < 1e-5


def test_observed_acceleration_is_the_derivative_of_the_velocity(toy: ToyPendulum) -> None:
    """qdd = dh pdd + d2h[pd, pd] matches central differences of qd (error O(dt^2), ~1e-4 of |qdd| here;
    leaving out d2h would miss by O(1))."""
    traj = toy.simulate(None, 1.0, initial=_state(toy, (1.0, -0.8), (1.0, 2.0)))
    assert isinstance(traj, Trajectory) and traj.dt == pytest.approx(TrainSettings().dt)
    fd = (traj.qd[2:] - traj.qd[:-2]) / (2 * traj.dt)
    np.testing.assert_allclose(traj.qdd[1:-1], fd, atol=1e-3 * np.abs(traj.qdd).max())


# ----------------------------------------------------------------------------- data and training
def test_dataset(dataset: ToyDataset, toy: ToyPendulum) -> None:
    """(N, K, 4) arrays of finite observed states on the manifold; forces exactly in the regulation runs."""
    k_len = int(round(SCALE.duration / TrainSettings().dt))
    for name in ("q", "qd", "qdd", "tau"):
        arr = getattr(dataset, name)
        assert arr.shape == (SCALE.n_unforced + SCALE.n_regulation, k_len, 4)
        assert np.all(np.isfinite(arr))
    np.testing.assert_allclose(dataset.q, toy.h(dataset.q_aug), atol=1e-15)
    unforced = dataset.kind == "unforced"
    assert np.all(dataset.tau[unforced] == 0)
    assert np.all(np.abs(dataset.tau[~unforced]).max(axis=(1, 2)) > 1.0)


def test_training_reduces_the_loss(trained: tuple[ROLNN, list[dict], Path]) -> None:
    """A few epochs of the generic training loop on the toy windows lower the loss (measured: 7.5 -> 3.8)."""
    model, log, out = trained
    assert (model.n, model.d) == (4, 2)
    assert [e["epoch"] for e in log] == list(range(SCALE.epochs + 1))
    totals = np.array([e["total"] for e in log])
    assert np.all(np.isfinite(totals))
    assert totals[-1] < 0.75 * totals[0]
    assert (out / "final.pt").is_file()
    assert json.loads((out / "log.json").read_text())["meta"]["system"] == {"name": "toy"}


# ----------------------------------------------------------------------------- control
class ExactToyLatent:
    """The exact reduced model: z = p = P y (d rho = P = [I 0]) with the analytic M, C, D, g as latent terms."""

    def __init__(self, toy: ToyPendulum) -> None:
        self.toy = toy

    def __call__(self, q: np.ndarray, qd: np.ndarray) -> LatentTerms:
        t, p, pd = self.toy, q[:2], qd[:2]
        return LatentTerms(p, np.eye(2, 4), pd, t.mass_matrix_phys(p), t.coriolis_phys(p, pd), t.b * np.eye(2),
                           t.gravity_phys(p))


def test_latent_pd_plus_with_exact_model_regulates(toy: ToyPendulum) -> None:
    """The latent PD+ law, lifted by d rho^T and applied through dh^T, regulates the toy when its latent model is
    exact (the plumbing of system and controller, without a learned model): 0.23 -> < 1e-3 in 2 s."""
    p_d = np.array([0.8, -0.5])
    y_d = toy.h(p_d)
    ctrl = LatentPDPlus(SimpleNamespace(n=4, d=2), (50.0, 50.0), (10.0, 10.0), ConstantReference(y_d),
                        latent=ExactToyLatent(toy), latent_reference=lambda t: (p_d, np.zeros(2), np.zeros(2)))
    traj = toy.simulate(ctrl, 2.0)
    err = np.linalg.norm(traj.q - y_d, axis=1)
    assert err[0] > 0.2
    assert err[-1] < 1e-3


def test_learned_latent_controller_in_closed_loop(toy: ToyPendulum, trained: tuple[ROLNN, list[dict], Path]) -> None:
    """The learned latent PD+ law runs the toy in closed loop (a briefly trained model need not reach the set
    point): finite, of the right shapes, its force the controller's at the recorded states and booked exactly in
    the energy; make_controller("rolnn", ...) builds the same law."""
    model = trained[0]
    ref = ConstantReference(_state(toy, (0.3, 0.2), (0.0, 0.0))[0])
    kp, kd = np.array([20.0, 20.0]), np.array([4.0, 4.0])
    ctrl = LatentPDPlus(model, kp, kd, ref)
    initial = toy.initial_state()
    traj = toy.simulate(ctrl, 0.5, initial=initial)
    for name in ("q", "qd", "qdd", "tau"):
        assert getattr(traj, name).shape == (500, 4)
        assert np.all(np.isfinite(getattr(traj, name)))
    assert np.abs(traj.tau).max() > 0.1
    assert np.abs(traj.q - toy.simulate(None, 0.5, initial=initial).q).max() > 1e-2  # the force changed the run
    assert energy_balance(toy, traj)["defect"] < 1e-5

    built = make_controller("rolnn", ref, kp, kd, model=model)
    assert isinstance(built, LatentPDPlus)
    for k in range(0, 500, 50):
        np.testing.assert_allclose(ctrl(traj.t[k], traj.q[k], traj.qd[k]), traj.tau[k], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(built(traj.t[k], traj.q[k], traj.qd[k]), traj.tau[k], rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------- the command line
def test_registered_training_entry(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """rolnn.systems.register makes the toy a ``python -m rolnn train --system toy`` system (unregistered after,
    so that no other test sees it)."""
    systems.register("toy", train_cli)
    try:
        assert "toy" in systems.names() and systems.train_entry("toy") is train_cli
        assert rolnn.__main__.main(["train", "--system", "toy", "--out", str(tmp_path), "--epochs", "1"]) == 0
        assert "stopped at epoch 1 of 1" in capsys.readouterr().out
        assert (tmp_path / "final.pt").is_file()
    finally:
        systems.unregister("toy")
    assert "toy" not in systems.names()


def test_your_own_arrays_become_runs_and_a_cached_training(dataset: ToyDataset, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """runs_from_arrays: (runs, samples, n) or one run, qdd by central differences (second order: exact for a
    quadratic), clear errors; train_cached: the same training asked again reuses its folder, a changed one not."""
    from rolnn.core.training import runs_from_arrays, train_cached

    t = np.arange(50) * 0.01
    q = np.stack([t**2, t], axis=1)
    runs = runs_from_arrays(q, np.stack([2 * t, np.ones_like(t)], axis=1), np.zeros_like(q), 0.01)
    assert runs.q.shape == (1, 50, 2) and np.allclose(runs.qdd[0, 1:-1], [2.0, 0.0])
    with pytest.raises(ValueError, match="dt must be the positive sampling period"):
        runs_from_arrays(q, q, q, 0.0)
    with pytest.raises(ValueError, match="must share one shape"):
        runs_from_arrays(q, q[:-1], q, 0.01)
    with pytest.raises(ValueError, match="NaN or inf"):
        runs_from_arrays(np.where(q > 0.2, np.nan, q), q, q, 0.01)
    monkeypatch.setenv("ROLNN_CACHE", str(tmp_path))
    s = toy_settings(SCALE, epochs=2, checkpoint_every=2)
    windows = make_windows(runs_from_arrays(dataset.q, dataset.qd, dataset.tau, 1e-3), s.n_windows, s.horizon)
    _, log, out = train_cached(windows, s, TOY_MODEL, name="mine")
    _, again, out_again = train_cached(windows, s, TOY_MODEL, name="mine")
    assert out_again == out and out.parent == tmp_path / "runs" and len(again) == len(log) == 3
    _, _, other = train_cached(windows, toy_settings(SCALE, epochs=3, checkpoint_every=3), TOY_MODEL, name="mine")
    assert other != out


def test_a_published_run_seeds_a_fresh_cache_and_a_corrupted_one_fails(dataset: ToyDataset, tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """publish_run copies a finished cached run (no lock files; every file's sha256 in PUBLISHED.json); a fresh
    cache (a fresh clone's) then reads it through train_cached instead of training: the same log, to the epochs'
    recorded seconds (a retraining would time its epochs anew), and the same weights; a published file that does not
    match fails with a message and copies nothing; an unfinished run is not published."""
    from rolnn.core import checkpoints as ck
    from rolnn.core.training import runs_from_arrays, train_cached

    monkeypatch.setattr(ck, "published_runs_dir", lambda: tmp_path / "published")
    monkeypatch.setenv("ROLNN_CACHE", str(tmp_path / "first"))
    s = toy_settings(SCALE, epochs=2, checkpoint_every=2)
    windows = make_windows(runs_from_arrays(dataset.q, dataset.qd, dataset.tau, 1e-3), s.n_windows, s.horizon)
    model, log, out = train_cached(windows, s, TOY_MODEL, name="mine")
    (tmp_path / "unfinished").mkdir()
    with pytest.raises(ValueError, match="no finished run"):
        ck.publish_run(tmp_path / "unfinished")
    pub = ck.publish_run(out)
    assert pub == tmp_path / "published" / out.name and not list(pub.glob("*.lock"))
    assert {"final.pt", "checkpoint.pt", "log.json", "PUBLISHED.json"} <= {p.name for p in pub.iterdir()}

    monkeypatch.setenv("ROLNN_CACHE", str(tmp_path / "fresh"))
    seeded, again, out_again = train_cached(windows, s, TOY_MODEL, name="mine")
    assert out_again == tmp_path / "fresh" / "runs" / out.name and again == log
    for a, b in zip(model.state_dict().values(), seeded.state_dict().values(), strict=True):
        assert torch.equal(a, b)

    raw = bytearray((pub / "final.pt").read_bytes())
    raw[-10] ^= 0xFF
    (pub / "final.pt").write_bytes(bytes(raw))
    monkeypatch.setenv("ROLNN_CACHE", str(tmp_path / "other"))
    with pytest.raises(ValueError, match="incomplete or corrupted.*final.pt"):
        train_cached(windows, s, TOY_MODEL, name="mine")
    assert not (tmp_path / "other" / "runs" / out.name).exists()
