"""Symbolic (SymPy) helpers for the geometry of Lagrangian reduced-order models (paper Sec. background,
App. latent_convergence_bounds): Christoffel Coriolis matrices, pullbacks through an embedding,
second derivatives d2f[v, v], the M-orthogonal inverse and the projection alignment disturbance.

Matrices are ``sympy.Matrix``; vectors are column matrices.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import sympy as sp


def jacobian(f: sp.Matrix, x: sp.Matrix) -> sp.Matrix:
    """df/dx, (m, 1) x (n, 1) -> (m, n)."""
    return sp.Matrix(f).jacobian(sp.Matrix(x))


def second_derivative(f: sp.Matrix, x: sp.Matrix, v: sp.Matrix) -> sp.Matrix:
    """d2f(x)[v, v] = sum_ij d2f/dx_i dx_j v_i v_j, (m, 1)."""
    jv = jacobian(f, x) * v
    return jacobian(jv, x) * v


def christoffel_coriolis(m: sp.Matrix, q: sp.Matrix, qd: sp.Matrix) -> sp.Matrix:
    """C_ij = 1/2 sum_k (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) qd_k (after eq. equationsofmotion)."""
    n = m.shape[0]
    return sp.Matrix(n, n, lambda i, j: sp.Rational(1, 2) * sum(
        (sp.diff(m[i, j], q[k]) + sp.diff(m[i, k], q[j]) - sp.diff(m[j, k], q[i])) * qd[k] for k in range(n)))


def time_derivative(m: sp.Matrix, q: sp.Matrix, qd: sp.Matrix) -> sp.Matrix:
    """d/dt M(q(t)) = sum_k dM/dq_k qd_k."""
    return sum((sp.diff(m, q[k]) * qd[k] for k in range(len(q))), sp.zeros(*m.shape))


def gradient(v: sp.Expr, q: sp.Matrix) -> sp.Matrix:
    """dV/dq as a column."""
    return sp.Matrix([sp.diff(v, qi) for qi in q])


def m_orthogonal_inverse(dphi: sp.Matrix, m: sp.Matrix) -> sp.Matrix:
    """Eq. riemannian_pseudoinverse_of_embedding: (dphi^T M dphi)^-1 dphi^T M, (d, n)."""
    return (dphi.T * m * dphi).inv() * dphi.T * m


@dataclass
class LagrangianSystem:
    """A full-order system in coordinates q with M(q), V(q), D(q) (SymPy expressions)."""

    q: sp.Matrix
    qd: sp.Matrix
    M: sp.Matrix
    V: sp.Expr
    D: sp.Matrix

    @property
    def C(self) -> sp.Matrix:
        return christoffel_coriolis(self.M, self.q, self.qd)

    @property
    def g(self) -> sp.Matrix:
        return gradient(self.V, self.q)

    def at(self, q_val: sp.Matrix, qd_val: sp.Matrix) -> dict[str, sp.Matrix]:
        """M, C, D, g evaluated at q = q_val, qd = qd_val."""
        sub = dict(zip(list(self.q) + list(self.qd), list(q_val) + list(qd_val), strict=True))
        return {"M": self.M.subs(sub), "C": self.C.subs(sub), "D": self.D.subs(sub), "g": self.g.subs(sub)}


@dataclass
class Reduction:
    """An embedding phi: z -> q and a point reduction rho: q -> z with rho o phi = id."""

    z: sp.Matrix
    zd: sp.Matrix
    phi: sp.Matrix
    rho: sp.Matrix  # in the full coordinates q of the system

    def dphi(self) -> sp.Matrix:
        return jacobian(self.phi, self.z)

    def d2phi(self) -> sp.Matrix:
        return second_derivative(self.phi, self.z, self.zd)

    def on_manifold(self, expr: sp.Matrix, q: sp.Matrix) -> sp.Matrix:
        return expr.subs(dict(zip(list(q), list(self.phi), strict=True)))

    def tangent_maps(self, q: sp.Matrix, qd: sp.Matrix) -> tuple[sp.Matrix, sp.Matrix]:
        """d rho and d2rho[qd, qd] on the embedded submanifold, q = phi(z), with qd = d phi zd (its tangent
        velocities): the maps of eqs. projectionproperty and app_simplification_d2_rho."""
        qd_on = self.dphi() * self.zd
        drho = self.on_manifold(jacobian(self.rho, q), q)
        d2rho = self.on_manifold(second_derivative(self.rho, q, qd), q).subs(dict(zip(list(qd), list(qd_on),
                                                                                     strict=True)))
        return drho, d2rho


def pullback(system: LagrangianSystem, red: Reduction) -> dict[str, sp.Matrix | sp.Expr]:
    """Eqs. pullback_dynamic_parameters and pullback_dissipation: Mcheck = dphi^T M dphi, Dcheck likewise,
    gcheck = dphi^T g (= d(V o phi)/dz); Ccheck from the Christoffel symbols of Mcheck."""
    dphi = red.dphi()
    qd_on = dphi * red.zd
    full = system.at(red.phi, qd_on)
    m_c = sp.simplify(dphi.T * full["M"] * dphi)
    return {
        "M": m_c,
        "D": sp.simplify(dphi.T * full["D"] * dphi),
        "g": sp.simplify(dphi.T * full["g"]),
        "V": sp.simplify(system.V.subs(dict(zip(list(system.q), list(red.phi), strict=True)))),
        "C": christoffel_coriolis(m_c, red.z, red.zd),
        "full": full,
    }


def delta_perp_definition(m_c: sp.Matrix, c_c: sp.Matrix, d_c: sp.Matrix, g_c: sp.Matrix, drho: sp.Matrix,
                          d2rho_qd: sp.Matrix, full: dict, qd: sp.Matrix, zd: sp.Matrix, tau_c: sp.Matrix) -> sp.Matrix:
    """Eq. check_delta_perp_projection_alignment_error_def_appendix (with tau_c, DESIGN section 8):
    Mc drho M^-1 drho^T tau_c - tau_c + Mc d2rho[qd, qd] + (Cc + Dc) zd - Mc drho M^-1 (C + D) qd
    + gc - Mc drho M^-1 g."""
    m_inv = full["M"].inv()
    proj = m_c * drho * m_inv
    return (proj * drho.T * tau_c - tau_c + m_c * d2rho_qd + (c_c + d_c) * zd
            - proj * (full["C"] + full["D"]) * qd + g_c - proj * full["g"])


def delta_perp_three_terms(m_c: sp.Matrix, drho: sp.Matrix, dphi: sp.Matrix, d2phi_zd: sp.Matrix, full: dict,
                           qd: sp.Matrix, tau_c: sp.Matrix) -> tuple[sp.Matrix, sp.Matrix, sp.Matrix]:
    """Eq. app_check_delta_perp_sum_of_terms_form: the three terms of Delta_perp on the submanifold."""
    m_inv = full["M"].inv()
    n = dphi.shape[0]
    t1 = (m_c * drho * m_inv * drho.T - sp.eye(m_c.shape[0])) * tau_c
    t2 = dphi.T * full["M"] * (sp.eye(n) - dphi * drho) * d2phi_zd
    t3 = (dphi.T - m_c * drho * m_inv) * ((full["C"] + full["D"]) * qd + full["g"])
    return t1, t2, t3


def is_zero(expr: sp.Matrix | sp.Expr) -> bool:
    """True if every entry simplifies to exactly 0."""
    mat = sp.Matrix([expr]) if not isinstance(expr, sp.MatrixBase) else expr
    return all(sp.simplify(sp.expand_trig(e)) == 0 for e in mat)


def show(label: str, expr: sp.Matrix | sp.Expr) -> None:
    """Display ``label = expr`` as typeset math in a notebook (IPython's ``Math``, the LaTeX of ``expr``)."""
    from IPython.display import Math, display

    display(Math(label + " = " + sp.latex(expr)))


def numeric(expr: sp.Matrix | sp.Expr, values: dict) -> sp.Matrix:
    """Evaluate at a point (to show that an expression is *not* identically zero, cheaply)."""
    mat = sp.Matrix([expr]) if not isinstance(expr, sp.MatrixBase) else expr
    return mat.subs(values).evalf()


def lyapunov_derivative(m_c: sp.Matrix, c_c: sp.Matrix, d_c: sp.Matrix, kp: sp.Matrix, kd: sp.Matrix,
                        z: sp.Matrix, zd: sp.Matrix, e: sp.Matrix, ed: sp.Matrix) -> tuple[sp.Expr, sp.Expr]:
    """Cor. latent_system_converges: V = 1/2 ed^T Mc ed + 1/2 e^T Kp e along the nominal closed loop
    Mc edd = -(Cc + Dc + Kd) ed - Kp e. Returns (Vdot computed directly, the claimed -ed^T (Dc + Kd) ed)
    (eq. lyapunov_derivative_simple); they agree because Mdot - 2C is skew (Mdot = C + C^T)."""
    edd = m_c.inv() * (-(c_c + d_c + kd) * ed - kp * e)
    mdot = time_derivative(m_c, z, zd)
    vdot = (ed.T * m_c * edd)[0] + sp.Rational(1, 2) * (ed.T * mdot * ed)[0] + (ed.T * kp * e)[0]
    return vdot, -(ed.T * (d_c + kd) * ed)[0]


@dataclass
class IdentityChecks:
    """A record of symbolic identity checks: ``checks(name, expr)`` simplifies ``expr`` (:func:`is_zero`), prints
    the verdict and the time it took, and records ``{"exactly_zero", "seconds"}`` under ``name`` in ``record``
    (which also takes other entries, e.g. values at a sample point). Returns None (a notebook cell ending with a
    check shows only its printed verdict)."""

    record: dict = field(default_factory=dict)

    def __call__(self, name: str, expr: sp.Matrix | sp.Expr) -> None:
        t0 = time.perf_counter()
        ok = is_zero(expr)
        self.record[name] = {"exactly_zero": bool(ok), "seconds": round(time.perf_counter() - t0, 2)}
        print(f"{name}: {'simplifies to 0' if ok else 'NOT ZERO'} ({self.record[name]['seconds']} s)")

    @property
    def all_exact(self) -> bool:
        """Every recorded check simplified to 0."""
        return all(c.get("exactly_zero", True) for c in self.record.values())
