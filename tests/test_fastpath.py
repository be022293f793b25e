"""The training fast path against its oracle, the reference path (``reference=True``).

In float64 the loss and every parameter gradient of the fast path (one autograd node per RK4 stage, numba kernels
for the eigen-decompositions and the Daleckii-Krein Frechet derivatives, first-order AE jets, a VJP for the
pulled-back force) must match the reference path to 1e-8 relative, on random models and windows, for the
pendulum and the puppet architecture, with and without learned actuation and for both ways of holding the
input; the kernels' building blocks are checked against high-precision and LAPACK answers; the committed
models' losses are reproduced.
"""

from __future__ import annotations

import json

import mpmath
import numpy as np
import pytest
import torch

from rolnn.core import kernels
from rolnn.core.checkpoints import checkpoint_dir
from rolnn.core.model import ROLNN, ModelConfig, load_pretrained

F64 = torch.float64
REL = 1e-8


@pytest.fixture
def gen() -> torch.Generator:
    return torch.Generator().manual_seed(7)


def _dd2_exact(a: float, b: float, c: float) -> float:
    """exp[a, b, c] = sum_n h_n(a, b, c) / (n + 2)! in 40-digit arithmetic."""
    with mpmath.workdps(40):
        a, b, c = mpmath.mpf(a), mpmath.mpf(b), mpmath.mpf(c)
        e1, e2, e3 = a + b + c, a * b + b * c + c * a, a * b * c
        h = [mpmath.mpf(1), e1, e1 * e1 - e2]
        total = h[0] / 2 + h[1] / 6 + h[2] / 24
        fact = mpmath.mpf(24)
        for n in range(3, 150):
            h.append(e1 * h[n - 1] - e2 * h[n - 2] + e3 * h[n - 3])
            fact *= n + 2
            total += h[n] / fact
        return float(total)


@pytest.mark.parametrize("scale", [3.0, 1.0, 0.1, 1e-2, 1e-4, 1e-8, 0.0])
def test_divided_differences_match_high_precision(scale):
    """First and second divided differences of exp, for spreads from 3 down to coincident eigenvalues."""
    rng = np.random.default_rng(int(1e3 * scale) + 1)
    worst1 = worst2 = 0.0
    for _ in range(20):
        lam = rng.normal(size=3) * scale + rng.normal()
        f1 = np.empty((3, 3))
        t2 = np.empty((3, 3, 3))
        kernels._divided_differences(lam, f1)
        kernels._second_divided_differences(lam, f1, t2)
        for i in range(3):
            for j in range(3):
                with mpmath.workdps(40):
                    x, y = mpmath.mpf(lam[i]), mpmath.mpf(lam[j])
                    ex = float(mpmath.exp(x) if x == y else (mpmath.exp(x) - mpmath.exp(y)) / (x - y))
                worst1 = max(worst1, abs(f1[i, j] - ex) / ex)
                for k in range(3):
                    ex2 = _dd2_exact(lam[i], lam[j], lam[k])
                    worst2 = max(worst2, abs(t2[i, j, k] - ex2) / ex2)
    assert worst1 < 1e-12
    assert worst2 < 1e-12


@pytest.mark.parametrize("d", [1, 2, 3, 6, 7])
def test_jacobi_eigendecomposition(d, gen):
    """Cyclic Jacobi: U orthogonal and U diag(l) U^T = A to round-off, also for repeated eigenvalues, a diagonal
    and the zero matrix; started from a nearby matrix's eigenvectors (the RK4 warm start) it gives the same."""
    rng = np.random.default_rng(d)
    q, _ = np.linalg.qr(rng.normal(size=(d, d)))
    cases = [rng.normal(size=(d, d)), q @ np.diag(np.r_[np.ones(max(d - 1, 1)), 2.0][:d]) @ q.T,
             np.diag(rng.normal(size=d)), np.zeros((d, d)), 50 * rng.normal(size=(d, d))]
    for a in cases:
        a = 0.5 * (a + a.T)
        lam, u = np.empty(d), np.empty((d, d))
        kernels._jacobi(a.copy(), lam, u)
        np.testing.assert_allclose(u.T @ u, np.eye(d), atol=1e-13)
        np.testing.assert_allclose(u @ np.diag(lam) @ u.T, a, atol=1e-13 * max(1.0, np.abs(a).max()))
        np.testing.assert_allclose(np.sort(lam), np.linalg.eigvalsh(a), atol=1e-12 * max(1.0, np.abs(a).max()))
        b = a + 1e-4 * (lambda e: e + e.T)(rng.normal(size=(d, d)))
        lam2, u2 = np.empty(d), np.empty((d, d))
        kernels._eig_warm(b, u, True, np.empty((d, d)), np.empty((d, d)), np.empty((d, d)), lam2, u2)
        np.testing.assert_allclose(u2 @ np.diag(lam2) @ u2.T, b, atol=1e-13 * max(1.0, np.abs(b).max()))
        np.testing.assert_allclose(u2.T @ u2, np.eye(d), atol=1e-13)


@pytest.mark.parametrize("d,hidden", [(3, (32, 32)), (6, (16, 16, 8)), (2, (8,))])
def test_acceleration_node_gradcheck(d, hidden, gen):
    """The fused node: finite differences in float64 (z, zd, tau), any number of hidden layers."""
    lnn = ROLNN.from_config(ModelConfig(dims=(15, 12, d), hidden=hidden), dtype=F64).lnn
    z = (0.5 * torch.randn(4, d, generator=gen, dtype=F64)).requires_grad_()
    zd = torch.randn(4, d, generator=gen, dtype=F64).requires_grad_()
    tau = torch.randn(4, d, generator=gen, dtype=F64).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b, c: lnn.acceleration(a, b, c), (z, zd, tau))
    assert torch.autograd.gradcheck(lambda a, b: lnn.acceleration(a, b), (z, zd))


def _loss_and_grads(model: ROLNN, q, qd, tau, hold: str, reference: bool):
    model.zero_grad()
    terms = model.loss(q, qd, tau, 1e-3, 1e-5, hold=hold, reference=reference)
    terms.total.backward()
    grads = {n: (p.grad.clone() if p.grad is not None else torch.zeros_like(p)) for n, p in model.named_parameters()}
    values = {k: float(v) for k, v in terms.as_floats().items()}
    return values, grads


CASES = {
    "pendulum, force held per stage": (ModelConfig(), "force", 8, 0),
    "pendulum, latent force held per step": (ModelConfig(), "latent", 8, 1),
    "pendulum net, latent dimension 6, 3 hidden layers": (ModelConfig(dims=(15, 12, 6), hidden=(16, 16, 8)),
                                                          "force", 6, 2),
    "puppet (351-128-64-32-6, learned actuation), latent hold": (
        ModelConfig(dims=(351, 128, 64, 32, 6), n_inputs=3), "latent", 3, 3),
    "puppet, force held per stage": (ModelConfig(dims=(351, 128, 64, 32, 6), n_inputs=3), "force", 3, 4),
    "puppet AE without actuation": (ModelConfig(dims=(351, 128, 64, 32, 6)), "latent", 3, 5),
}


@pytest.mark.parametrize("name", list(CASES))
def test_fast_loss_and_every_gradient_match_reference(name):
    """Eq. loss_RO_LNN and d loss / d theta for every parameter: fast path = reference to 1e-8 relative (float64)."""
    config, hold, batch, seed = CASES[name]
    g = torch.Generator().manual_seed(seed)
    model = ROLNN.from_config(ModelConfig(**{**config.to_dict(), "seed": seed}), dtype=F64)
    n = config.dims[0]
    q = 0.3 * torch.randn(batch, 11, n, generator=g, dtype=F64)
    qd = torch.randn(batch, 11, n, generator=g, dtype=F64)
    width = n if config.n_inputs is None else config.n_inputs
    tau = torch.randn(batch, 10, width, generator=g, dtype=F64)
    ref_v, ref_g = _loss_and_grads(model, q, qd, tau, hold, reference=True)
    fast_v, fast_g = _loss_and_grads(model, q, qd, tau, hold, reference=False)
    for k in ("total", "ae", "lnn_latent", "lnn_full", "weight_decay"):
        assert fast_v[k] == pytest.approx(ref_v[k], rel=REL, abs=1e-300), k
    assert set(fast_g) == set(ref_g)
    for k, gr in ref_g.items():
        err = float((fast_g[k] - gr).norm())
        assert err <= REL * float(gr.norm()) or err == 0.0, (k, err, float(gr.norm()))


def test_rollout_warm_start_changes_nothing(gen):
    """The eigenvectors carried from stage to stage only start the Jacobi iterations: same rollout as without."""
    model = ROLNN.from_config(ModelConfig(), dtype=F64)
    z0 = 0.4 * torch.randn(6, 3, generator=gen, dtype=F64)
    zd0 = torch.randn(6, 3, generator=gen, dtype=F64)
    z, zd = model.rollout(z0, zd0, None, 1e-3, steps=20)
    zz, vv = z0, zd0
    for _ in range(20):
        def acc(a, b):
            return model.lnn.acceleration(a, b)  # a fresh call: no warm start
        k1v, k1a = vv, acc(zz, vv)
        k2v, k2a = vv + 5e-4 * k1a, acc(zz + 5e-4 * k1v, vv + 5e-4 * k1a)
        k3v, k3a = vv + 5e-4 * k2a, acc(zz + 5e-4 * k2v, vv + 5e-4 * k2a)
        k4v, k4a = vv + 1e-3 * k3a, acc(zz + 1e-3 * k3v, vv + 1e-3 * k3a)
        zz = zz + 1e-3 / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        vv = vv + 1e-3 / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
    torch.testing.assert_close(z[:, -1], zz, atol=1e-12, rtol=0)
    torch.testing.assert_close(zd[:, -1], vv, atol=1e-12, rtol=0)


def test_fast_path_float32_matches_reference(gen):
    """Training precision: float32 fast and reference losses and gradients agree to float32 round-off."""
    model = ROLNN.from_config(ModelConfig())
    q = 0.3 * torch.randn(16, 11, 15, generator=gen)
    qd = torch.randn(16, 11, 15, generator=gen)
    tau = torch.randn(16, 10, 15, generator=gen)
    ref_v, ref_g = _loss_and_grads(model, q, qd, tau, "force", reference=True)
    fast_v, fast_g = _loss_and_grads(model, q, qd, tau, "force", reference=False)
    assert fast_v["total"] == pytest.approx(ref_v["total"], rel=1e-5)
    for k, gr in ref_g.items():
        assert float((fast_g[k] - gr).norm()) <= 1e-4 * float(gr.norm()) + 1e-12, k


@pytest.mark.slow
@pytest.mark.parametrize("run", ["pendulum", "pendulum_coupled", "puppet"])
def test_committed_models_loss_reproduced(run):
    """The committed, finished models are not retrained: on their committed training windows the default training
    path (fused for the pendulum, stage-wise for the puppet's learned actuation) gives (float32) the loss that the
    training log recorded at epoch 0 (by the code of that time), and the same loss as the reference and the
    stage-wise path for the final model."""
    from rolnn.core.training import TrainSettings, evaluate, make_windows
    from rolnn.systems.pendulum.config import TRAIN_SET, pendulum_params
    from rolnn.systems.pendulum.data import generate_dataset
    from rolnn.systems.puppet.data import generate_puppet_dataset
    from rolnn.systems.puppet.training import PUPPET_SETTINGS, make_puppet_windows

    log = json.loads((checkpoint_dir() / run / "log.json").read_text())
    from rolnn.systems.pendulum.training import PAPER_PENDULUM_SETTINGS

    s = {"puppet": PUPPET_SETTINGS, "pendulum": PAPER_PENDULUM_SETTINGS}.get(run, TrainSettings())
    assert log["meta"]["train_settings"]["hold"] == s.hold
    assert log["meta"]["train_settings"]["batch_size"] == s.batch_size
    if run == "puppet":
        w = make_puppet_windows(generate_puppet_dataset(progress=False), s.n_windows, s.horizon, s.dt, s.seed)
    else:  # the committed pendulum models of the `paper` variant and of the `coupled` one
        ds = generate_dataset(TRAIN_SET, pendulum_params("coupled" if run == "pendulum_coupled" else "paper"),
                              progress=False)
        w = make_windows(ds, s.n_windows, s.horizon, s.seed)
    torch.set_num_threads(1)
    initial = load_pretrained(run, "epoch_0000", dtype=torch.float32)
    logged = log["epochs"][0]
    got = evaluate(initial, w, s)
    for k in ("total", "ae", "lnn_latent", "lnn_full"):
        assert got[k] == pytest.approx(logged[k], rel=1e-6), k
    final = load_pretrained(run, "final", dtype=torch.float32)
    sub = slice(0, 500)
    with torch.no_grad():
        ref = final.loss(w.q[sub], w.qd[sub], w.tau[sub], s.dt, s.weight_decay, hold=s.hold, reference=True)
        fast = final.loss(w.q[sub], w.qd[sub], w.tau[sub], s.dt, s.weight_decay, hold=s.hold)
        stagewise = final.loss(w.q[sub], w.qd[sub], w.tau[sub], s.dt, s.weight_decay, hold=s.hold, fused=False)
    for k in ("total", "ae", "lnn_latent", "lnn_full"):
        assert fast.as_floats()[k] == pytest.approx(ref.as_floats()[k], rel=1e-5), k
        assert fast.as_floats()[k] == pytest.approx(stagewise.as_floats()[k], rel=1e-5), k


# ----------------------------------------------------------------------------- the fused path and ensembles
FUSED_CASES = {k: v for k, v in CASES.items() if v[0].n_inputs is None}


@pytest.mark.parametrize("name", list(FUSED_CASES))
@pytest.mark.parametrize("fused", [True, False], ids=["fused", "stagewise"])
def test_fused_and_stagewise_paths_match_reference(name, fused):
    """Both training paths (the fused rollout node, the default where it applies, and the stage-wise nodes) give
    eq. loss_RO_LNN and every gradient of the reference path to 1e-8 (float64), for either hold."""
    config, hold, batch, seed = FUSED_CASES[name]
    for h in ("force", "latent"):
        g = torch.Generator().manual_seed(seed)
        model = ROLNN.from_config(ModelConfig(**{**config.to_dict(), "seed": seed}), dtype=F64)
        n = config.dims[0]
        q = 0.3 * torch.randn(batch, 11, n, generator=g, dtype=F64)
        qd = torch.randn(batch, 11, n, generator=g, dtype=F64)
        tau = torch.randn(batch, 10, n, generator=g, dtype=F64)
        ref_v, ref_g = _loss_and_grads(model, q, qd, tau, h, reference=True)
        model.zero_grad()
        terms = model.loss(q, qd, tau, 1e-3, 1e-5, hold=h, fused=fused)
        terms.total.backward()
        for k in ("total", "ae", "lnn_latent", "lnn_full", "weight_decay"):
            assert terms.as_floats()[k] == pytest.approx(ref_v[k], rel=REL, abs=1e-300), (h, k)
        for k, p in model.named_parameters():
            err = float((p.grad - ref_g[k]).norm())
            assert err <= REL * float(ref_g[k].norm()) or err == 0.0, (h, k, err)


def test_fused_path_is_the_default_where_it_applies():
    from rolnn.core.fused import fused_supported

    assert fused_supported(ROLNN.from_config(ModelConfig()))
    assert not fused_supported(ROLNN.from_config(ModelConfig(dims=(9, 6, 2), hidden=(8,), n_inputs=3)))
    with pytest.raises(ValueError, match="exclude each other"):
        m = ROLNN.from_config(ModelConfig())
        m.loss(torch.zeros(2, 3, 15), torch.zeros(2, 3, 15), torch.zeros(2, 2, 15), 1e-3, reference=True, fused=True)


def test_fused_losses_of_an_ensemble_equal_each_model_alone():
    """K models (other seeds, other batches, other weight decays) in one fused pass: each model's loss terms and
    every gradient equal those of the reference path for that model alone (float64, 1e-8); no gradient crosses
    from one model to another."""
    from rolnn.core.fused import fused_losses

    g = torch.Generator().manual_seed(5)
    for config, hold in ((ModelConfig(), "force"), (ModelConfig(dims=(15, 12, 6), hidden=(16, 16, 8)), "latent")):
        models = [ROLNN.from_config(ModelConfig(**{**config.to_dict(), "seed": s}), dtype=F64) for s in range(3)]
        q = 0.3 * torch.randn(3, 5, 8, 15, generator=g, dtype=F64)
        qd = torch.randn(3, 5, 8, 15, generator=g, dtype=F64)
        tau = torch.randn(3, 5, 7, 15, generator=g, dtype=F64)
        wds = [1e-5, 0.0, 3e-4]
        for m in models:
            m.zero_grad()
        terms = fused_losses(models, q, qd, tau, 1e-3, wds, hold=hold)
        torch.stack([t.total for t in terms]).sum().backward()
        got = [{k: p.grad.clone() for k, p in m.named_parameters()} for m in models]
        for i, m in enumerate(models):
            ref_v, ref_g = _loss_and_grads_wd(m, q[i], qd[i], tau[i], hold, wds[i])
            for k in ("total", "ae", "lnn_latent", "lnn_full", "weight_decay"):
                assert terms[i].as_floats()[k] == pytest.approx(ref_v[k], rel=REL, abs=1e-300), (i, k)
            for k, gr in ref_g.items():
                err = float((got[i][k] - gr).norm())
                assert err <= REL * float(gr.norm()) or err == 0.0, (i, k, err)


def _loss_and_grads_wd(model: ROLNN, q, qd, tau, hold: str, wd: float):
    model.zero_grad()
    terms = model.loss(q, qd, tau, 1e-3, wd, hold=hold, reference=True)
    terms.total.backward()
    return ({k: float(v) for k, v in terms.as_floats().items()},
            {n: (p.grad.clone() if p.grad is not None else torch.zeros_like(p)) for n, p in model.named_parameters()})


def test_fused_rollout_refuses_a_second_backward_and_reuses_its_tapes(gen):
    """One backward per forward (its tapes go back to a pool, which the next rollout of the same shapes reuses:
    the same numbers again)."""
    model = ROLNN.from_config(ModelConfig(), dtype=F64)
    q = 0.3 * torch.randn(4, 6, 15, generator=gen, dtype=F64)
    qd = torch.randn(4, 6, 15, generator=gen, dtype=F64)
    tau = torch.randn(4, 5, 15, generator=gen, dtype=F64)
    grads = []
    for _ in range(2):
        model.zero_grad()
        model.loss(q, qd, tau, 1e-3, 1e-5).total.backward()
        grads.append([p.grad.clone() for p in model.parameters()])
    for a, b in zip(*grads, strict=True):
        assert torch.equal(a, b)
    loss = model.loss(q, qd, tau, 1e-3, 1e-5).total
    loss.backward(retain_graph=True)
    with pytest.raises(RuntimeError, match="one backward per forward"):
        loss.backward()


def test_vectorised_exp_log1p_softplus_sigmoid_to_round_off():
    """The rollout kernels' own exp (x <= 0), log1p (0 <= e <= 1), softplus and sigmoid (libm-free, so that the
    loops vectorise) against numpy and torch: 1e-15 relative over the whole range, torch's softplus threshold."""
    from rolnn.core import rollout_kernels as rk

    x = np.concatenate([-np.logspace(-14, np.log10(708.0), 4000), [0.0, -0.5 * np.log(2.0)]])
    out = np.empty_like(x)
    rk._exp_nonpositive(x, x.size, out, np.empty_like(x))
    np.testing.assert_allclose(out, np.exp(x), rtol=1e-15, atol=0)
    below = np.array([-709.0, -1e4])
    rk._exp_nonpositive(below, 2, out[:2], np.empty(2))
    assert np.all(out[:2] == 0.0)
    e = np.concatenate([np.logspace(-300, 0, 4000), [0.0, rk._SQRT2_M1, np.nextafter(rk._SQRT2_M1, 1.0)]])
    got = np.array([rk._log1p_unit(v) for v in e])
    np.testing.assert_allclose(got, np.log1p(e), rtol=1e-15, atol=0)
    a = np.concatenate([np.linspace(-60, 60, 2401), [-800.0, 19.999, 20.0, 20.001, 800.0]])
    n = a.size
    h, s = np.empty((1, n)), np.empty((1, n))
    rk._softplus_sigmoid(a[None], 1, n, h, s, np.empty(n), np.empty(n), np.empty(n))
    t = torch.tensor(a)
    h2, s2 = np.empty((2, 7)), np.empty((2, 7))  # a chunk not full: row by row
    rk._softplus_sigmoid(a[:14].reshape(2, 7), 2, 5, h2, s2, np.empty(14), np.empty(14), np.empty(14))
    np.testing.assert_allclose(h2[:, :5], torch.nn.functional.softplus(t[:14].reshape(2, 7)).numpy()[:, :5],
                               rtol=1e-15)
    np.testing.assert_allclose(h[0], torch.nn.functional.softplus(t).numpy(), rtol=1e-15, atol=1e-300)
    np.testing.assert_allclose(s[0], torch.sigmoid(t).numpy(), rtol=2e-15, atol=1e-300)


@pytest.mark.parametrize("n_out,n_in", [(1, 1), (3, 5), (7, 4), (32, 32), (6, 33)])
def test_blocked_products_match_numpy(n_out, n_in):
    """The 4 x 4 blocked layer products (and their transposes and outer products) of the rollout kernels on padded
    blocks, every remainder shape."""
    from rolnn.core import rollout_kernels as rk

    rng = np.random.default_rng(n_out * 100 + n_in)
    w = rng.normal(size=(40, 40))
    b = rng.normal(size=40)
    x = rng.normal(size=(40, 13))
    g = rng.normal(size=(40, 13))
    cn = 11
    out = np.full((40, 13), np.nan)
    rk._affine(w, b, n_out, n_in, x, cn, out)
    np.testing.assert_allclose(out[:n_out, :cn], b[:n_out, None] + w[:n_out, :n_in] @ x[:n_in, :cn], rtol=1e-13)
    rk._matvec_t(w, n_out, n_in, g, cn, out)
    np.testing.assert_allclose(out[:n_in, :cn], w[:n_out, :n_in].T @ g[:n_out, :cn], rtol=1e-13)
    gw = np.ones((40, 40))
    rk._outer(gw, n_out, n_in, g, x, cn)
    np.testing.assert_allclose(gw[:n_out, :n_in], 1.0 + g[:n_out, :cn] @ x[:n_in, :cn].T, rtol=1e-13)
    assert np.all(gw[n_out:] == 1.0) and np.all(gw[:, n_in:] == 1.0)


def test_kernels_keep_the_thread_count_torch_was_given():
    """numba's first set_num_threads starts its OpenMP pool and resets the process's OpenMP thread count, which
    torch reads: a process that asked torch for one thread must still have one after the kernels ran (in a fresh
    interpreter where numba may start as many threads as there are cores)."""
    import os
    import subprocess
    import sys

    code = ("import torch; torch.set_num_threads(1)\n"
            "from rolnn.core.model import ROLNN, ModelConfig\n"
            "m = ROLNN.from_config(ModelConfig())\n"
            "q, qd, tau = torch.randn(4, 4, 15), torch.randn(4, 4, 15), torch.randn(4, 3, 15)\n"
            "m.loss(q, qd, tau, 1e-3, fused=False).total.backward()\n"
            "m.loss(q, qd, tau, 1e-3).total.backward()\n"
            "print(torch.get_num_threads())\n")
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "1"


def test_fused_rollout_over_several_chunks_and_threads(monkeypatch):
    """A batch cut into chunks (the last one short) gives the numbers of one chunk, and the chunk size fills the
    threads."""
    from rolnn.core import rollout_kernels
    from rolnn.core.fused import chunk_size

    assert chunk_size(1, 500, 1) == rollout_kernels.CHUNK and chunk_size(1, 32, 1) == 32
    assert chunk_size(1, 128, 2) == 64 and chunk_size(4, 128, 2) == 128 and chunk_size(1, 1, 2) == 1
    g = torch.Generator().manual_seed(3)
    model = ROLNN.from_config(ModelConfig(seed=3), dtype=F64)
    q = 0.3 * torch.randn(37, 6, 15, generator=g, dtype=F64)
    qd = torch.randn(37, 6, 15, generator=g, dtype=F64)
    tau = torch.randn(37, 5, 15, generator=g, dtype=F64)
    results = []
    for chunk in (64, 16):
        monkeypatch.setattr(rollout_kernels, "CHUNK", chunk)
        model.zero_grad()
        terms = model.loss(q, qd, tau, 1e-3, 1e-5)
        terms.total.backward()
        results.append((float(terms.total), [p.grad.clone() for p in model.parameters()]))
    assert results[1][0] == pytest.approx(results[0][0], rel=1e-13)
    for a, b in zip(results[0][1], results[1][1], strict=True):
        torch.testing.assert_close(b, a, rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize("hold", ["force", "latent"])
def test_rollout_without_gradients_runs_fused_with_the_stagewise_numbers(hold, monkeypatch):
    """Under no_grad a rollout runs by the compiled kernels in pieces (each continuing from the last state of the
    one before): the stage-wise numbers to round-off, with and without forces; with gradients on it stays
    stage-wise (and differentiable); a model with learned actuation is refused by the fused helper."""
    from rolnn.core import fused as fused_mod

    monkeypatch.setattr(fused_mod, "ROLLOUT_PIECE", 7)  # 20 steps: pieces of 7, 7, 6
    g = torch.Generator().manual_seed(5)
    model = ROLNN.from_config(ModelConfig(seed=5), dtype=F64)
    z0 = 0.4 * torch.randn(9, 3, generator=g, dtype=F64)
    zd0 = torch.randn(9, 3, generator=g, dtype=F64)
    tau = torch.randn(9, 20, 15, generator=g, dtype=F64)
    with torch.no_grad():
        for force in (tau, None):
            ref = model.rollout(z0, zd0, force, 1e-3, steps=20, hold=hold, fused=False)
            calls: list[int] = []
            real = fused_mod.FusedRollout.apply

            def counted(*a, calls=calls, real=real):
                calls.append(1)
                return real(*a)

            monkeypatch.setattr(fused_mod.FusedRollout, "apply", counted)
            out = model.rollout(z0, zd0, force, 1e-3, steps=20, hold=hold)
            monkeypatch.setattr(fused_mod.FusedRollout, "apply", real)
            assert len(calls) == 3
            for a, b in zip(out, ref, strict=True):
                assert a.shape == (9, 21, 3)
                torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
    z, _ = model.rollout(z0.requires_grad_(), zd0, tau, 1e-3)
    z[:, -1].sum().backward()
    assert z0.grad is not None and torch.isfinite(z0.grad).all()
    with pytest.raises(ValueError, match="learned actuation"):
        fused_mod.fused_rollout(ROLNN.from_config(ModelConfig(n_inputs=2), dtype=F64), z0.detach(), zd0,
                                tau[..., :2], 1e-3)
