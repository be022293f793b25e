"""Geometry: biorthogonal manifold, SPD exponential and its derivatives, M-orthogonal projections."""

from __future__ import annotations

import geoopt
import numpy as np
import pytest
import torch

from rolnn.core.geometry import (
    BiorthogonalManifold,
    biorthogonal_init,
    expm_frechet,
    expm_frechet_dk,
    expm_taylor,
    m_orthogonal_inverse,
    riemannian_angle,
    solve_sylvester_spd,
    sym,
    vec_to_sym,
)

F64 = torch.float64


@pytest.fixture
def gen() -> torch.Generator:
    return torch.Generator().manual_seed(7)


def random_point(gen: torch.Generator, n: int = 8, k: int = 3) -> torch.Tensor:
    man = BiorthogonalManifold()
    x = torch.randn(2, n, k, generator=gen, dtype=F64)
    return man.projx(x)


def test_projx_lands_on_manifold_and_is_not_a_no_op(gen):
    man = BiorthogonalManifold()
    x = torch.randn(2, 8, 3, generator=gen, dtype=F64)
    assert not man.check_point_on_manifold(x)
    y = man.projx(x)
    phi, psi = man.split(y)
    torch.testing.assert_close(psi.T @ phi, torch.eye(3, dtype=F64), atol=1e-12, rtol=0)
    torch.testing.assert_close(man.projx(y), y, atol=1e-12, rtol=0)  # idempotent


def test_tangent_projection_and_retraction(gen):
    man = BiorthogonalManifold()
    x = random_point(gen)
    u = torch.randn(2, 8, 3, generator=gen, dtype=F64)
    v = man.proju(x, u)
    man.assert_check_vector_on_tangent(x, v, atol=1e-12)
    torch.testing.assert_close(man.proju(x, v), v, atol=1e-12, rtol=0)  # projection
    # orthogonal: the removed part is normal, <u - v, w> = 0 for tangent w
    w = man.proju(x, torch.randn(2, 8, 3, generator=gen, dtype=F64))
    assert abs(float(man.inner(x, u - v, w))) < 1e-12
    y = man.retr(x, 0.3 * v)
    man.assert_check_point_on_manifold(y, atol=1e-12)
    # first-order: retr(x, t v) = x + t v + O(t^2)
    t = 1e-5
    torch.testing.assert_close((man.retr(x, t * v) - x) / t, v, atol=1e-4, rtol=0)
    man.assert_check_vector_on_tangent(y, man.transp(x, y, v), atol=1e-12)


def test_sylvester_solver(gen):
    a = torch.randn(4, 4, generator=gen, dtype=F64)
    b = torch.randn(4, 4, generator=gen, dtype=F64)
    p, q = a @ a.T + torch.eye(4, dtype=F64), b @ b.T + torch.eye(4, dtype=F64)
    r = torch.randn(4, 4, generator=gen, dtype=F64)
    x = solve_sylvester_spd(p, q, r)
    torch.testing.assert_close(p @ x + x @ q, r, atol=1e-12, rtol=0)


def test_riemannian_adam_stays_on_manifold(gen):
    """Psi^T Phi = I to 1e-6 after 200 RiemannianAdam steps on a float64 problem."""
    man = BiorthogonalManifold()
    w = geoopt.ManifoldParameter(biorthogonal_init(10, 4, gen, torch.float64), manifold=man)
    target = torch.randn(10, 4, generator=gen, dtype=F64)
    opt = geoopt.optim.RiemannianAdam([w], lr=1e-2)
    losses = []
    for _ in range(200):
        loss = ((w[0] - target) ** 2).sum() + ((w[1] - 0.5 * target) ** 2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    phi, psi = man.split(w.detach())
    assert float((psi.T @ phi - torch.eye(4, dtype=F64)).abs().max()) < 1e-6
    assert losses[-1] < 0.9 * losses[0]  # it optimises (the constrained optimum is not 0)


def test_vec_to_sym():
    v = torch.arange(1.0, 7.0, dtype=F64)
    s = vec_to_sym(v, 3)
    torch.testing.assert_close(s, torch.tensor([[1.0, 2.0, 3.0], [2.0, 4.0, 5.0], [3.0, 5.0, 6.0]], dtype=F64))
    with pytest.raises(ValueError, match="expected 6 entries"):
        vec_to_sym(torch.ones(5, dtype=F64), 3)


@pytest.mark.parametrize("scale", [0.1, 1.0, 8.0])
def test_expm_taylor_matches_matrix_exp(gen, scale):
    s = sym(torch.randn(5, 3, 3, generator=gen, dtype=F64)) * scale
    e = sym(torch.randn(5, 2, 3, 3, generator=gen, dtype=F64))
    x, lf = expm_taylor(s, e)
    ref = torch.linalg.matrix_exp(s)
    torch.testing.assert_close(x, ref, atol=1e-12 * float(ref.abs().max()), rtol=1e-12)
    ref_x, ref_l = expm_frechet(s[:, None], e)
    torch.testing.assert_close(lf, ref_l, atol=1e-11 * float(ref_l.abs().max()), rtol=1e-11)


def test_daleckii_krein_near_coincident_eigenvalues(gen):
    e = sym(torch.randn(3, 3, generator=gen, dtype=F64)).numpy()
    for gap in (1e-2, 1e-7, 1e-13, 0.0):
        s = np.diag([0.3, 0.3 + gap, -1.2])
        rot = np.linalg.qr(np.random.default_rng(0).standard_normal((3, 3)))[0]
        s = rot @ s @ rot.T
        ref = expm_frechet(torch.tensor(s), torch.tensor(e))[1].numpy()
        np.testing.assert_allclose(expm_frechet_dk(s, e), ref, atol=1e-12)


def test_expm_taylor_gradcheck(gen):
    s = sym(torch.randn(2, 3, 3, generator=gen, dtype=F64)).requires_grad_()
    e = sym(torch.randn(2, 1, 3, 3, generator=gen, dtype=F64)).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: expm_taylor(a, b), (s, e))


def test_m_orthogonal_inverse_and_angle(rng):
    n, d = 6, 2
    a = rng.standard_normal((n, n))
    mass = a @ a.T + n * np.eye(n)
    dphi = rng.standard_normal((n, d))
    pinv = m_orthogonal_inverse(dphi, mass)
    np.testing.assert_allclose(pinv @ dphi, np.eye(d), atol=1e-12)
    p_perp = dphi @ pinv
    np.testing.assert_allclose(p_perp @ p_perp, p_perp, atol=1e-12)
    qd = rng.standard_normal((50, n))
    alpha = riemannian_angle(np.broadcast_to(p_perp, (50, n, n)), qd, np.broadcast_to(mass, (50, n, n)))
    np.testing.assert_allclose(alpha, np.pi / 2, atol=1e-6)
    # an oblique projection (Euclidean pseudo-inverse) is not M-orthogonal
    p_euc = dphi @ np.linalg.pinv(dphi)
    alpha_e = riemannian_angle(np.broadcast_to(p_euc, (50, n, n)), qd, np.broadcast_to(mass, (50, n, n)))
    assert alpha_e.min() < np.pi / 2 - 1e-3
