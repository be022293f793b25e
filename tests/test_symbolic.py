"""SymPy helpers on known closed forms, and each identity check shown able to fail."""

from __future__ import annotations

import sympy as sp

from rolnn.core.symbolic import (
    LagrangianSystem,
    Reduction,
    christoffel_coriolis,
    delta_perp_definition,
    delta_perp_three_terms,
    is_zero,
    jacobian,
    lyapunov_derivative,
    m_orthogonal_inverse,
    numeric,
    pullback,
    second_derivative,
)

r, th, rd, thd = sp.symbols("r theta rd thetad", real=True)
x, y, xd, yd = sp.symbols("x y xd yd", real=True)


def polar() -> tuple[LagrangianSystem, Reduction]:
    """A unit point mass in the plane seen in polar coordinates (a known answer)."""
    sys_ = LagrangianSystem(sp.Matrix([x, y]), sp.Matrix([xd, yd]), sp.eye(2), sp.Integer(0), sp.zeros(2, 2))
    red = Reduction(sp.Matrix([r, th]), sp.Matrix([rd, thd]), sp.Matrix([r * sp.cos(th), r * sp.sin(th)]),
                    sp.Matrix([sp.sqrt(x**2 + y**2), sp.atan2(y, x)]))
    return sys_, red


def test_polar_pullback_known_answer():
    sys_, red = polar()
    pb = pullback(sys_, red)
    assert is_zero(pb["M"] - sp.diag(1, r**2))
    # the centripetal and Coriolis forces of polar coordinates
    assert is_zero(pb["C"] * red.zd - sp.Matrix([-r * thd**2, 2 * r * rd * thd]))
    # and a wrong answer is detected
    assert not is_zero(pb["C"] * red.zd - sp.Matrix([-r * thd**2, r * rd * thd]))


def test_second_derivative_and_jacobian():
    f = sp.Matrix([x**2 * y])
    assert is_zero(jacobian(f, sp.Matrix([x, y])) - sp.Matrix([[2 * x * y, x**2]]))
    assert is_zero(second_derivative(f, sp.Matrix([x, y]), sp.Matrix([xd, yd])) - sp.Matrix([2 * y * xd**2
                                                                                            + 4 * x * xd * yd]))


def test_christoffel_of_two_link_arm():
    """Planar 2-link arm, unit masses at the tips, unit lengths: h = -sin(q2) known closed form."""
    q1, q2, v1, v2 = sp.symbols("q1 q2 v1 v2", real=True)
    m = sp.Matrix([[3 + 2 * sp.cos(q2), 1 + sp.cos(q2)], [1 + sp.cos(q2), 1]])
    c = christoffel_coriolis(m, sp.Matrix([q1, q2]), sp.Matrix([v1, v2]))
    h = -sp.sin(q2)
    assert is_zero(c - sp.Matrix([[h * v2, h * (v1 + v2)], [-h * v1, 0]]))


def test_m_orthogonal_inverse_and_delta_perp_checks_can_fail():
    a = sp.symbols("a", positive=True)
    dphi = sp.Matrix([[1], [a]])
    m = sp.diag(2, 3)
    pinv = m_orthogonal_inverse(dphi, m)
    assert is_zero(pinv * dphi - sp.eye(1))
    # Delta_perp with an M-orthogonal reduction of a linear embedding vanishes; with another it does not
    sys_ = LagrangianSystem(sp.Matrix([x, y]), sp.Matrix([xd, yd]), m, 4 * x**2 + y**2, sp.diag(1, 2))
    z, zd, tau = sp.symbols("z zd tau", real=True)
    red = Reduction(sp.Matrix([z]), sp.Matrix([zd]), sp.Matrix([z, a * z]), sp.Matrix([x]))
    pb = pullback(sys_, red)
    args = (pb["M"], pb["C"], pb["D"], pb["g"])
    qd = red.dphi() * red.zd
    zero = sp.zeros(1, 1)
    ok = delta_perp_definition(*args, pinv, zero, pb["full"], qd, red.zd, sp.Matrix([tau]))
    assert is_zero(ok)
    other = sp.Matrix([[1, 0]])  # rho(q) = x: also rho o phi = id, but not M-orthogonal
    bad = delta_perp_definition(*args, other, zero, pb["full"], qd, red.zd, sp.Matrix([tau]))
    assert numeric(bad, {a: 1, z: 0.3, zd: 0.2, tau: 1.0})[0] != 0
    terms = delta_perp_three_terms(pb["M"], other, red.dphi(), red.d2phi(), pb["full"], qd, sp.Matrix([tau]))
    assert is_zero(bad - sum(terms, sp.zeros(1, 1)))
    assert not is_zero(bad - terms[0])  # a wrong decomposition is caught


def test_lyapunov_derivative_polar():
    sys_, red = polar()
    pb = pullback(sys_, red)
    e = sp.Matrix(sp.symbols("e1 e2", real=True))
    ed = sp.Matrix(sp.symbols("ed1 ed2", real=True))
    kp, kd = sp.diag(3, 4), sp.diag(1, 2)
    vdot, claim = lyapunov_derivative(pb["M"], pb["C"], pb["D"], kp, kd, red.z, red.zd, e, ed)
    # exact for any ed and zd, because Mdot(zd) - 2 C(z, zd) is skew-symmetric
    assert is_zero(sp.Matrix([vdot - claim]))
    # with a non-Christoffel factorisation of the same forces (C' = C + S, S zd = 0 but S not skew) it fails
    s_bad = sp.Matrix([[0, 0], [red.zd[1], -red.zd[0]]])
    vdot_bad, _ = lyapunov_derivative(pb["M"], pb["C"] + s_bad, pb["D"], kp, kd, red.z, red.zd, e, ed)
    assert not is_zero(sp.Matrix([vdot_bad - claim]))
