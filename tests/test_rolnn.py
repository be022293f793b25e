"""The RO-LNN: autoencoder projection properties, closed-form derivatives, latent Lagrangian structure,
loss, checkpoints and training (resume, NaN handling)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from torch.func import jacrev, jvp

from rolnn.core.autoencoder import BiorthogonalAutoencoder, SmoothLeakyActivation
from rolnn.core.checkpoints import verify_checkpoint
from rolnn.core.lagrangian import LatentLNN
from rolnn.core.model import ROLNN, ModelConfig
from rolnn.core.training import TrainSettings, Windows, train

F64 = torch.float64


@pytest.fixture
def model() -> ROLNN:
    return ROLNN.from_config(ModelConfig(seed=3), dtype=F64)


@pytest.fixture
def gen() -> torch.Generator:
    return torch.Generator().manual_seed(11)


def test_activation_is_invertible_with_paper_slopes():
    act = SmoothLeakyActivation()
    x = torch.linspace(-20, 20, 2001, dtype=F64)
    torch.testing.assert_close(act.minus(act.plus(x)[0])[0], x, atol=1e-12, rtol=0)
    t = math.pi / 10
    slopes = sorted([float(act.plus(torch.tensor([-1e4], dtype=F64))[1]), float(act.plus(torch.tensor([1e4],
                     dtype=F64))[1])])
    assert slopes == pytest.approx(sorted([math.tan(math.pi / 4 - t), 1 / math.tan(math.pi / 4 - t)]), rel=1e-3)
    with pytest.raises(ValueError, match="t must lie"):
        SmoothLeakyActivation(1.0)


def test_projection_properties(model, gen):
    """Eq. projectionproperty: rho(phi(z)) = z and d rho(phi(z)) d phi(z) = I, to 1e-10."""
    z = 2 * torch.randn(64, 3, generator=gen, dtype=F64)
    q = model.decode(z)
    torch.testing.assert_close(model.encode(q), z, atol=1e-10, rtol=0)
    eye = torch.eye(3, dtype=F64).expand(64, 3, 3)
    torch.testing.assert_close(model.encoder_jacobian(q) @ model.decoder_jacobian(z), eye, atol=1e-10, rtol=0)


def test_closed_form_jacobians_match_autograd(model, gen):
    q = torch.randn(4, 15, generator=gen, dtype=F64)
    qd = torch.randn(4, 15, generator=gen, dtype=F64)
    z = torch.randn(4, 3, generator=gen, dtype=F64)
    zd = torch.randn(4, 3, generator=gen, dtype=F64)
    for i in range(4):
        j_enc = jacrev(lambda x: model.encode(x[None])[0])(q[i])
        torch.testing.assert_close(model.encoder_jacobian(q[i:i + 1])[0], j_enc, atol=1e-12, rtol=0)
        j_dec = jacrev(lambda x: model.decode(x[None])[0])(z[i])
        torch.testing.assert_close(model.decoder_jacobian(z[i:i + 1])[0], j_dec, atol=1e-12, rtol=0)

    def second(f, x, v):  # d2f(x)[v, v] by nested forward mode
        return jvp(lambda y: jvp(f, (y,), (v,))[1], (x,), (v,))[1]

    _, _, zd_cf, d2rho = model.ae.encode_jet(q, qd)
    torch.testing.assert_close(d2rho, second(model.encode, q, qd), atol=1e-11, rtol=0)
    torch.testing.assert_close(zd_cf, jvp(model.encode, (q,), (qd,))[1], atol=1e-12, rtol=0)
    _, _, qd_cf, d2phi = model.ae.decode_jet(z, zd)
    torch.testing.assert_close(d2phi, second(model.decode, z, zd), atol=1e-11, rtol=0)
    torch.testing.assert_close(qd_cf, jvp(model.decode, (z,), (zd,))[1], atol=1e-12, rtol=0)


def test_gradcheck_of_closed_form_terms(gen):
    lnn = LatentLNN(2, hidden=(5,), seed=1).to(F64)
    z = torch.randn(3, 2, generator=gen, dtype=F64, requires_grad=True)
    zd = torch.randn(3, 2, generator=gen, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: lnn.acceleration(a, b), (z, zd))
    ae = BiorthogonalAutoencoder((5, 3, 2), dtype=F64, seed=2)
    q = torch.randn(3, 5, generator=gen, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: ae.encoder_jacobian(x), (q,))


def test_latent_lagrangian_structure(model, gen):
    lnn = model.lnn
    z = torch.randn(16, 3, generator=gen, dtype=F64)
    zd = torch.randn(16, 3, generator=gen, dtype=F64)
    for mat in (lnn.mass(z), lnn.damping(z)):
        torch.testing.assert_close(mat, mat.transpose(-1, -2), atol=1e-12, rtol=0)
        assert float(torch.linalg.eigvalsh(mat).min()) > 0
    m, dm = lnn.mass_derivatives(z)
    dm_ad = torch.stack([jacrev(lambda x: lnn.mass(x[None])[0])(z[i]) for i in range(16)])
    torch.testing.assert_close(dm, dm_ad, atol=1e-11, rtol=1e-11)
    c = lnn.coriolis(z, zd)
    mdot = torch.einsum("bijk,bk->bij", dm, zd)
    n = mdot - 2 * c
    torch.testing.assert_close(n, -n.transpose(-1, -2), atol=1e-11, rtol=0)  # Mdot - 2C skew
    torch.testing.assert_close((c @ zd[..., None])[..., 0], lnn.terms(z, zd)["Czd"], atol=1e-11, rtol=0)
    g_ad = torch.stack([jacrev(lambda x: lnn.potential(x[None])[0])(z[i]) for i in range(16)])
    torch.testing.assert_close(lnn.gravity(z), g_ad, atol=1e-12, rtol=0)


def test_undamped_latent_energy_conserved_to_rk4_order(model, gen, monkeypatch):
    """Unforced, undamped latent dynamics conserve energy; RK4's drift falls ~16x when dt halves. (The damping is
    patched out of the reference path: the fast path's D = expm(S_D) is SPD by construction; the two paths are
    compared in tests/test_fastpath.py.)"""
    monkeypatch.setattr(model.lnn, "damping", lambda z: torch.zeros(z.shape[0], 3, 3, dtype=F64))
    z0 = 0.5 * torch.randn(4, 3, generator=gen, dtype=F64)
    zd0 = torch.randn(4, 3, generator=gen, dtype=F64)
    drifts = []
    for dt, steps in ((0.02, 25), (0.01, 50)):
        z, zd = model.rollout(z0, zd0, None, dt, steps=steps, reference=True)
        e = model.lnn.energy(z.reshape(-1, 3), zd.reshape(-1, 3)).reshape(4, steps + 1)
        drifts.append(float((e - e[:, :1]).abs().max()))
        assert drifts[-1] < 1e-3 * float(e.abs().max())
    assert drifts[0] / drifts[1] > 10  # fourth order: 2^4 = 16


def test_latent_force_is_pullback(model, gen):
    z = torch.randn(5, 3, generator=gen, dtype=F64)
    tau = torch.randn(5, 15, generator=gen, dtype=F64)
    j = model.decoder_jacobian(z)
    torch.testing.assert_close(model.latent_force(z, tau), (j.transpose(1, 2) @ tau[..., None])[..., 0])


def test_wrong_shapes_raise(model):
    with pytest.raises(ValueError, match=r"q must have shape \(batch, 15\)"):
        model.encode(torch.zeros(15, dtype=F64))
    with pytest.raises(ValueError, match=r"z must have shape \(batch, 3\)"):
        model.decode(torch.zeros(2, 4, dtype=F64))
    with pytest.raises(ValueError, match="zd must be a tensor"):
        model.lnn.coriolis(torch.zeros(2, 3, dtype=F64), torch.zeros(2, 2, dtype=F64))
    with pytest.raises(ValueError, match="expected q, qd"):
        model.loss(torch.zeros(2, 3, 15, dtype=F64), torch.zeros(2, 3, 15, dtype=F64),
                   torch.zeros(2, 3, 15, dtype=F64), 1e-3)
    with pytest.raises(ValueError, match="dims must be non-increasing"):
        BiorthogonalAutoencoder((3, 6))


def test_save_load_roundtrip_and_tamper_detection(model, gen, tmp_path):
    path = model.save(tmp_path / "m.pt")
    loaded = ROLNN.load(path)
    q = torch.randn(3, 15, generator=gen, dtype=F64)
    torch.testing.assert_close(loaded.encode(q), model.encode(q), atol=0, rtol=0)
    z = loaded.encode(q)
    torch.testing.assert_close(loaded.lnn.mass(z), model.lnn.mass(z), atol=0, rtol=0)
    raw = bytearray(path.read_bytes())
    raw[-100] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="corrupted or was modified"):
        ROLNN.load(path)
    with pytest.raises(ValueError, match="not listed"):
        verify_checkpoint(tmp_path / "other.pt", tmp_path / "MANIFEST.json")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ROLNN.load(tmp_path / "missing.pt")


def _tiny_windows(gen: torch.Generator, n: int = 64) -> Windows:
    """Windows of a known linear latent system seen through a fixed random embedding."""
    t = torch.arange(6, dtype=torch.float32) * 1e-3
    amp = torch.randn(n, 1, 3, generator=gen)
    ph = torch.rand(n, 1, 3, generator=gen) * 6.28
    zt = amp * torch.sin(3 * t[None, :, None] + ph)
    zdt = 3 * amp * torch.cos(3 * t[None, :, None] + ph)
    emb = torch.randn(3, 15, generator=gen) / 3
    return Windows(q=zt @ emb, qd=zdt @ emb, tau=torch.zeros(n, 5, 15))


def test_loss_decreases_on_a_tiny_problem(gen, tmp_path):
    w = _tiny_windows(gen)
    s = TrainSettings(n_windows=64, horizon=5, epochs=40, batch_size=32, snapshots=(), checkpoint_every=20)
    _, log = train(w, tmp_path, s, resume=False, progress=False, manifest=tmp_path / "MANIFEST.json")
    assert log[-1]["total"] < 0.5 * log[0]["total"]
    assert all(math.isfinite(e["total"]) for e in log)
    assert log[-1]["biorthogonality"] < 1e-5


def test_training_resumes_exactly(gen, tmp_path):
    w = _tiny_windows(gen)
    s = TrainSettings(n_windows=64, horizon=5, epochs=4, batch_size=32, snapshots=(0, 4), checkpoint_every=1)
    kw = {"progress": False}
    _, full = train(w, tmp_path / "a", s, resume=False, manifest=tmp_path / "a" / "MANIFEST.json", **kw)
    _, part = train(w, tmp_path / "b", s, resume=False, max_seconds=0.0, manifest=tmp_path / "b" / "MANIFEST.json",
                    **kw)
    assert part[-1]["epoch"] == 1  # stopped after one epoch, checkpointed
    _, rest = train(w, tmp_path / "b", s, resume=True, manifest=tmp_path / "b" / "MANIFEST.json", **kw)
    assert [e["epoch"] for e in rest] == [0, 1, 2, 3, 4]
    assert rest[-1]["total"] == pytest.approx(full[-1]["total"], rel=1e-6)
    assert (tmp_path / "b" / "final.pt").is_file() and (tmp_path / "b" / "epoch_0004.pt").is_file()
    manifest = json.loads((tmp_path / "b" / "MANIFEST.json").read_text())
    assert {"epoch_0000.pt", "epoch_0004.pt", "final.pt"} <= set(manifest)


def test_resume_refuses_changed_settings_and_logs_norms(gen, tmp_path):
    w = _tiny_windows(gen)
    s = TrainSettings(n_windows=64, horizon=5, epochs=1, batch_size=32, snapshots=(), checkpoint_every=1)
    _, log = train(w, tmp_path, s, resume=False, progress=False, manifest=tmp_path / "MANIFEST.json")
    assert {"norm_potential", "norm_mass", "norm_damping"} <= set(log[-1]) and log[-1]["norm_potential"] > 0
    assert "norm_actuation" not in log[-1]  # no learned actuation in this model
    with pytest.raises(ValueError, match=r"other settings \(weight_decay"):
        train(w, tmp_path, TrainSettings(**{**s.to_dict(), "weight_decay": 0.0}), resume=True, progress=False,
              manifest=tmp_path / "MANIFEST.json")
    # training longer is a change a resume allows
    _, more = train(w, tmp_path, TrainSettings(**{**s.to_dict(), "epochs": 2}), resume=True, progress=False,
                    manifest=tmp_path / "MANIFEST.json")
    assert [e["epoch"] for e in more] == [0, 1, 2]


def test_nan_stops_training_and_keeps_checkpoint(gen, tmp_path, monkeypatch):
    w = _tiny_windows(gen)
    s = TrainSettings(n_windows=64, horizon=5, epochs=3, batch_size=64, snapshots=(), checkpoint_every=1)
    train(w, tmp_path, TrainSettings(**{**s.to_dict(), "epochs": 1}), resume=False, progress=False,
          manifest=tmp_path / "MANIFEST.json")
    before = (tmp_path / "checkpoint.pt").read_bytes()
    loss = ROLNN.loss

    def nan_loss(self, q, *args, **kwargs):  # the same windows (a resume checks their hash), a NaN inside
        q = q.clone()
        q[0, 0, 0] = float("nan")
        return loss(self, q, *args, **kwargs)

    monkeypatch.setattr(ROLNN, "loss", nan_loss)
    with pytest.raises(FloatingPointError, match=r"non-finite loss at epoch 2.*last good checkpoint \(epoch 1\)"):
        train(w, tmp_path, s, resume=True, progress=False, manifest=tmp_path / "MANIFEST.json")
    assert (tmp_path / "checkpoint.pt").read_bytes() == before
    record = json.loads((tmp_path / "diverged.json").read_text())  # a reader of the run can tell it diverged
    assert record["epoch"] == 2 and record["last_checkpoint"] == 1 and "nan" in record["losses"]


def test_learned_actuation_shapes_force_and_roundtrip(gen, tmp_path):
    cfg = ModelConfig(dims=(9, 6, 2), hidden=(8,), n_inputs=3, actuation_hidden=(16, 16), seed=1)
    model = ROLNN.from_config(cfg, dtype=F64)
    q = torch.randn(4, 9, generator=gen, dtype=F64)
    b = model.actuation(q)
    assert b.shape == (4, 9, 3)
    z = torch.randn(4, 2, generator=gen, dtype=F64)
    u = torch.randn(4, 3, generator=gen, dtype=F64)
    expect = (model.decoder_jacobian(z).transpose(1, 2) @ (model.actuation(model.decode(z)) @ u[..., None]))[..., 0]
    torch.testing.assert_close(model.input_force(z, u), expect)
    zs, _ = model.rollout(z, torch.zeros_like(z), u[:, None, :].expand(4, 5, 3), 1e-3)
    assert zs.shape == (4, 6, 2)
    with pytest.raises(ValueError, match=r"tau must have shape \(batch, H, 3\)"):
        model.rollout(z, z, torch.zeros(4, 5, 9, dtype=F64), 1e-3)
    loaded = ROLNN.load(model.save(tmp_path / "act.pt"))
    torch.testing.assert_close(loaded.actuation(q), model.actuation(q), atol=0, rtol=0)
    loss = model.loss(q[:, None].expand(4, 3, 9).contiguous(), torch.zeros(4, 3, 9, dtype=F64),
                      torch.zeros(4, 2, 3, dtype=F64), 1e-3)
    assert torch.isfinite(loss.total)


def test_latent_hold_is_close_to_force_hold(model, gen):
    z = 0.3 * torch.randn(3, 3, generator=gen, dtype=F64)
    zd = torch.randn(3, 3, generator=gen, dtype=F64)
    tau = torch.randn(3, 10, 15, generator=gen, dtype=F64)
    zf, _ = model.rollout(z, zd, tau, 1e-3, hold="force")
    zl, _ = model.rollout(z, zd, tau, 1e-3, hold="latent")
    diff = float((zf - zl).abs().max())
    assert 0 < diff < 1e-3 * float((zf - z[:, None]).abs().max())  # an O(dt) model change, not a bug
    with pytest.raises(ValueError, match="hold must be"):
        model.rollout(z, zd, tau, 1e-3, hold="stage")


def test_encoder_jet_with_qdd_is_the_second_time_derivative_of_rho():
    """d^2/dt^2 rho(q(t)) = d rho qdd + d2rho[qd, qd]: against central differences along a parabola, float64."""
    torch.manual_seed(0)
    model = ROLNN.from_config(ModelConfig(seed=3), dtype=torch.float64)
    q0, v, a = (torch.randn(4, 15, dtype=torch.float64) for _ in range(3))
    with torch.no_grad():
        _, _, zd, zdd = model.ae.encode_jet(q0, v, jacobian=False, qdd=a)
        h = 1e-4
        curve = [model.encode(q0 + v * t + 0.5 * a * t * t) for t in (-h, 0.0, h)]
    assert torch.allclose(zd, (curve[2] - curve[0]) / (2 * h), rtol=1e-6, atol=1e-7)
    assert torch.allclose(zdd, (curve[2] - 2 * curve[1] + curve[0]) / h**2, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="qdd"):
        model.ae.encode_jet(q0, None, qdd=a)


def test_acceleration_loss_vanishes_on_the_models_own_lifted_dynamics():
    """Known answer: lift latent states and the LNN's own accelerations under d phi^T tau through phi; since
    rho o phi = id, the measured latent acceleration d rho qdd + d2rho[qd, qd] is the LNN's, and the loss is 0."""
    torch.manual_seed(1)
    model = ROLNN.from_config(ModelConfig(seed=4), dtype=torch.float64)
    b, h = 3, 4
    z = 0.3 * torch.randn(b * (h + 1), 3, dtype=torch.float64)
    zd = torch.randn(b * (h + 1), 3, dtype=torch.float64)
    tau = torch.randn(b, h, 15, dtype=torch.float64)
    tau_all = torch.cat([tau, tau[:, -1:]], dim=1).reshape(-1, 15)  # the last sample is not scored
    with torch.no_grad():
        zdd = model.latent_acceleration(z, zd, tau_all, reference=True)
        q, dphi, qd, d2phi = model.ae.decode_jet(z, zd)
        qdd = (dphi @ zdd[..., None])[..., 0] + d2phi
        shape = (b, h + 1, 15)
        loss = model.acceleration_loss(q.reshape(shape), qd.reshape(shape), qdd.reshape(shape), tau)
        wrong = model.acceleration_loss(q.reshape(shape), qd.reshape(shape), qdd.reshape(shape), 2 * tau)
    assert float(loss) < 1e-16 and float(wrong) > 1e-3
    with pytest.raises(ValueError, match="expected q, qd, qdd"):
        model.acceleration_loss(q.reshape(shape), qd.reshape(shape), qdd.reshape(shape)[:, :-1], tau)


def test_accel_weight_adds_the_logged_acceleration_term(tmp_path):
    from rolnn.core.training import TrainSettings, make_windows, train
    from rolnn.systems.pendulum.config import QUICK_TRAIN_SET, PendulumParams
    from rolnn.systems.pendulum.data import generate_dataset

    ds = generate_dataset(QUICK_TRAIN_SET, PendulumParams(), progress=False)
    windows = make_windows(ds, 16, 3, 0)
    cfg = ModelConfig(dims=(15, 6, 3), hidden=(8,))
    s = TrainSettings(n_windows=16, horizon=3, epochs=1, batch_size=8, snapshots=(), accel_weight=1e-3)
    _, log = train(windows, tmp_path / "acc", s, cfg, progress=False)
    assert all(np.isfinite(e["acceleration"]) and e["acceleration"] > 0 for e in log)
    _, plain = train(windows, tmp_path / "plain", TrainSettings(**{**s.to_dict(), "accel_weight": 0.0}), cfg,
                     progress=False)
    assert "acceleration" not in plain[-1] and plain[0]["total"] == log[0]["total"]  # the same start, the same l
    no_qdd = type(windows)(windows.q, windows.qd, windows.tau)
    with pytest.raises(ValueError, match="measured accelerations"):
        train(no_qdd, tmp_path / "none", s, cfg, progress=False)
    with pytest.raises(ValueError, match="accel_weight"):
        TrainSettings(accel_weight=-1.0)


# ----------------------------------------------------------------------------- several runs in one process
def _ensemble_specs(tmp_path, gen, settings_list, windows_list=None):
    from rolnn.core.training import RunSpec

    windows_list = windows_list or [_tiny_windows(gen) for _ in settings_list]
    return [RunSpec(w, tmp_path / f"run{i}", s, resume=False, manifest=tmp_path / f"run{i}" / "MANIFEST.json")
            for i, (w, s) in enumerate(zip(windows_list, settings_list, strict=True))]


def test_ensemble_runs_equal_the_runs_alone(gen, tmp_path):
    """Runs trained together (other seeds, learning rates, AMSGrad, weight decay, epochs; each its own windows and
    permutation) end where each ends alone: the same losses per epoch and the same weights, to float32 round-off;
    each run's folder holds its own snapshots, final model and log."""
    from rolnn.core.training import train_ensemble

    base = TrainSettings(n_windows=64, horizon=5, epochs=3, batch_size=16, snapshots=(0, 3), checkpoint_every=1)
    settings = [base, TrainSettings(**{**base.to_dict(), "seed": 1, "lr_lnn": 3e-3, "amsgrad": True}),
                TrainSettings(**{**base.to_dict(), "seed": 2, "weight_decay": 0.0, "epochs": 2})]
    windows = [_tiny_windows(gen) for _ in settings]
    together = train_ensemble(_ensemble_specs(tmp_path / "together", gen, settings, windows), progress=False)
    for i, (s, w) in enumerate(zip(settings, windows, strict=True)):
        alone_model, alone_log = train(w, tmp_path / f"alone{i}", s, resume=False, progress=False,
                                       manifest=tmp_path / f"alone{i}" / "MANIFEST.json")
        res = together[i]
        assert res.error is None
        assert [e["epoch"] for e in res.log] == list(range(s.epochs + 1))
        assert all(e["ensemble"] >= 2 for e in res.log[1:])
        for a, b in zip(res.log, alone_log, strict=True):
            assert a["total"] == pytest.approx(b["total"], rel=1e-5)
        for (k, p), q in zip(res.model.state_dict().items(), alone_model.state_dict().values(), strict=True):
            torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-6, msg=k)
        assert (tmp_path / "together" / f"run{i}" / "final.pt").is_file()
        assert (tmp_path / "together" / f"run{i}" / "epoch_0000.pt").is_file()


def test_ensemble_member_resumes_alone_and_a_diverging_member_stops_alone(gen, tmp_path):
    """A run of an ensemble is an ordinary run: it resumes alone from its checkpoint. A run whose loss turns
    non-finite stops with its error (its last checkpoint kept) while the others train to the end."""
    from rolnn.core.training import train_ensemble

    s = TrainSettings(n_windows=64, horizon=5, epochs=2, batch_size=32, snapshots=(), checkpoint_every=1)
    good, bad = _tiny_windows(gen), _tiny_windows(gen)
    bad.q[5, 2, 3] = float("nan")
    res = train_ensemble(_ensemble_specs(tmp_path, gen, [s, s], [good, bad]), progress=False)
    assert res[0].error is None and res[0].log[-1]["epoch"] == 2
    assert res[1].error is not None and "non-finite loss at epoch 1" in res[1].error
    assert (tmp_path / "run0" / "final.pt").is_file() and not (tmp_path / "run1" / "final.pt").exists()
    _, more = train(good, tmp_path / "run0", TrainSettings(**{**s.to_dict(), "epochs": 3}), resume=True,
                    progress=False, manifest=tmp_path / "run0" / "MANIFEST.json")
    assert [e["epoch"] for e in more] == [0, 1, 2, 3]


def test_ensemble_refuses_runs_that_cannot_share_a_step(gen, tmp_path):
    from rolnn.core.training import RunSpec, train_ensemble

    s = TrainSettings(n_windows=64, horizon=5, epochs=1, batch_size=32, snapshots=())
    other = TrainSettings(**{**s.to_dict(), "batch_size": 16})
    with pytest.raises(ValueError, match="share n_windows, horizon, batch_size"):
        train_ensemble(_ensemble_specs(tmp_path, gen, [s, other]), progress=False)
    w = _tiny_windows(gen)
    with pytest.raises(ValueError, match="one out_dir each"):
        train_ensemble([RunSpec(w, tmp_path / "x", s), RunSpec(w, tmp_path / "x", s)], progress=False)
    with pytest.raises(ValueError, match="at least one"):
        train_ensemble([], progress=False)


def test_freeze_ae_trains_only_the_lnn(gen, tmp_path):
    """The second stage of the two-stage recipe (issue 30): with ``freeze_ae`` the AE keeps its weights (to the
    round-off of the retraction, which re-projects them onto the manifold at each step), the LNN moves."""
    w = _tiny_windows(gen)
    s = TrainSettings(n_windows=64, horizon=5, epochs=2, batch_size=32, snapshots=(0, 2), checkpoint_every=1,
                      freeze_ae=True)
    train(w, tmp_path, s, resume=False, progress=False, manifest=tmp_path / "MANIFEST.json")
    before, after = (torch.load(tmp_path / f"epoch_{e:04d}.pt", weights_only=True) for e in (0, 2))
    ae = [k for k in before if k.startswith("ae.")]
    lnn = [k for k in before if k.startswith("lnn.")]
    assert ae and lnn
    assert max(float((before[k] - after[k]).abs().max()) for k in ae) < 1e-6
    assert max(float((before[k] - after[k]).abs().max()) for k in lnn) > 1e-5


def test_a_non_finite_extra_term_is_named_in_the_divergence_record(gen, tmp_path, monkeypatch):
    import rolnn.core.training as training

    w = _tiny_windows(gen)
    s = TrainSettings(n_windows=64, horizon=5, epochs=1, batch_size=64, snapshots=(), checkpoint_every=1,
                      effect_weight=1.0)

    def nan_extra(terms, *args):  # eq. loss_RO_LNN finite, the input-effect term NaN (as a rollout that blew up)
        terms.effect = torch.tensor(float("nan"), dtype=terms.ae.dtype)
        terms.extra["input_effect"] = float("nan")

    monkeypatch.setattr(training, "_add_effect", nan_extra)
    with pytest.raises(FloatingPointError, match=r"'input_effect': nan"):
        train(w, tmp_path, s, resume=False, progress=False, manifest=tmp_path / "MANIFEST.json")
    losses = json.loads((tmp_path / "diverged.json").read_text())["losses"]
    assert "'input_effect': nan" in losses and "'total': nan" not in losses
