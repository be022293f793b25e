"""The 15-DoF augmented pendulum (paper Sec. experiments:pendulum, App. datasets-models-pendulum).

Augmented coordinates ``q_aug = (q_pend (3), q_ms (12))``: a 3-link planar pendulum of uniform rods
(relative hinge angles, gravity, joint damping) and, fully decoupled from it, a horizontal planar
mass-spring-damper mesh of 6 point masses (x, y each). The robot observes ``q = h(q_aug)``, a smooth
diffeomorphism with a closed-form inverse (DESIGN section 3):

    y_pend = q_pend + (eps / 2) * sin(3 S q_pend)      (S: the 3 x 3 shift, (S p)_i = p_{i-1})
    y_ms   = q_ms + coupling * tanh(W q_pend)
    q      = R (y_pend, y_ms)

``coupling`` names the variant (DESIGN section 3): 0 (``paper``, the default) makes h block-diagonal, so that the
observed mesh is the physical mesh, rotated; 0.4 (``coupled``) mixes the pendulum into every observed mesh
coordinate.

with ``W`` a fixed random 12 x 3 matrix (scaled by 1/sqrt(3)) and ``R`` a fixed random rotation (of
the mesh block by default). ``dh`` is block-triangular with unit diagonal (``det dh = 1``), so ``h`` is
a global diffeomorphism with the inverse p_1 = y_1, p_i = y_i - (eps/2) sin(3 p_{i-1}),
q_ms = y_ms - coupling tanh(W p).

DESIGN section 3 proposed y_pend = q_pend + (eps/2) sin(3 y_ms[0:3]); we measured that with it a
torque on an observed pendulum coordinate pushes the light, soft mesh by 1.5 eps cos(.) N per N m, and
the controlled training runs swung the mesh by up to 3 m instead of ~1e-2 m. Here the observed pendulum
coordinates depend on the pendulum only, which keeps the mesh a small "noise" as in the paper.

Everything here is float64 numpy and broadcasts over leading batch dimensions: a state of shape
``(..., 15)`` gives matrices of shape ``(..., 15, 15)``. The analytic ``M, C, g, D`` are written
independently of MuJoCo; the tests check them against ``mj_fullM``, ``qfrc_bias`` and ``mj_inverse``.
In q-coordinates they are the pushforwards of the augmented ones:

    M = dh^-T M_aug dh^-1,   g = dh^-T g_aug,   D = dh^-T D_aug dh^-1,
    C = dh^-T (C_aug - M_aug dh^-1 dh_dot) dh^-1,

which is the Christoffel-symbol Coriolis matrix of ``M(q)`` (so ``Mdot - 2C`` is skew).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from tqdm import tqdm

from rolnn.control import Diverged
from rolnn.control.base import Controller, as_state
from rolnn.control.base import controller_output as _controller_output
from rolnn.core.training import DT
from rolnn.systems.base import Trajectory
from rolnn.systems.pendulum.config import MESH_EDGES, MESH_GRID, PendulumParams
from rolnn.systems.pendulum.observation import ObservationMap, mv, transpose

_T = np.tril(np.ones((3, 3)))  # absolute link angles theta = T q_pend


class AugmentedPendulum(ObservationMap):
    """The augmented pendulum: analytic dynamics in both coordinates and a MuJoCo simulator; the observation map
    q = h(q_aug) and its derivatives are those of :class:`~rolnn.systems.pendulum.observation.ObservationMap`.

    ``params`` defaults to :class:`rolnn.systems.pendulum.config.PendulumParams`.
    """

    n: int = 15
    m: int = 15  # fully actuated: a generalized force on every observed coordinate
    n_pend: int = 3
    n_mesh: int = 12

    def __init__(self, params: PendulumParams | None = None) -> None:
        self.params = params if params is not None else PendulumParams()
        p = self.params
        lengths = np.asarray(p.link_lengths, dtype=float)
        masses = np.asarray(p.link_masses, dtype=float)
        self.link_lengths = lengths
        self.link_masses = masses
        com = lengths / 2.0
        inertia = masses * lengths**2 / 12.0  # uniform rods about their centre, axis normal to plane
        self.link_inertia = inertia
        # r[k, j]: lever of absolute angle j in the position of the centre of mass of link k
        r = np.zeros((3, 3))
        for k in range(3):
            r[k, :k] = lengths[:k]
            r[k, k] = com[k]
        self._A = r.T @ np.diag(masses) @ r + np.diag(inertia)  # M_abs = A * cos(theta_i - theta_j)
        self._b = r.T @ masses  # V_pend = -g sum_j b_j cos(theta_j)

        # mesh: masses on a grid; coordinates ordered (x_0, y_0, x_1, y_1, ...)
        n_masses = MESH_GRID[0] * MESH_GRID[1]
        assert 2 * n_masses == self.n_mesh
        k_mesh = p.mesh_anchor_stiffness * np.eye(n_masses)
        for i, j in MESH_EDGES:
            e = np.zeros(n_masses)
            e[i], e[j] = 1.0, -1.0
            k_mesh += p.mesh_coupling_stiffness * np.outer(e, e)
        self.mesh_stiffness = np.kron(k_mesh, np.eye(2))  # (12, 12)
        self.mesh_rest = np.array(
            [[c * p.mesh_spacing, r_ * p.mesh_spacing] for r_ in range(MESH_GRID[0]) for c in range(MESH_GRID[1])]
        )

        self._M_mesh = p.mesh_mass * np.eye(self.n_mesh)
        self._D = np.diag([p.pend_damping] * 3 + [p.mesh_damping] * self.n_mesh)

        ObservationMap.__init__(self, p)
        self.variant = p.variant

        self.mj_model = mujoco.MjModel.from_xml_string(self.mjcf(DT))
        self._models: dict[float, mujoco.MjModel] = {DT: self.mj_model}

    # ------------------------------------------------------------------ MuJoCo model
    def mjcf(self, dt: float = DT) -> str:
        """The MJCF of the augmented system (augmented coordinates, RK4, contacts off)."""
        p = self.params
        lengths, masses, inertia = self.link_lengths, self.link_masses, self.link_inertia
        colors = ("0.12 0.47 0.71 1", "0.17 0.63 0.17 1", "0.84 0.15 0.16 1")

        def link(k: int) -> str:
            inner = link(k + 1) if k < 2 else f'<site name="ee" pos="0 0 {-lengths[k]:.12g}" size="0.03"/>'
            pos = "0 0 0" if k == 0 else f"0 0 {-lengths[k - 1]:.12g}"
            izz = 1e-3 * inertia[k]
            return (
                f'<body name="link{k + 1}" pos="{pos}">'
                f'<joint name="pend{k + 1}" type="hinge" axis="0 -1 0" damping="{p.pend_damping:.12g}"/>'
                f'<inertial pos="0 0 {-lengths[k] / 2:.12g}" mass="{masses[k]:.12g}" '
                f'diaginertia="{inertia[k]:.12g} {inertia[k]:.12g} {izz:.12g}"/>'
                f'<geom type="capsule" fromto="0 0 0 0 0 {-lengths[k]:.12g}" size="0.03" rgba="{colors[k]}"/>'
                f"{inner}</body>"
            )

        bodies = []
        for i, (x0, y0) in enumerate(self.mesh_rest):
            bodies.append(
                f'<body name="mass{i}" pos="{x0 - 0.3:.12g} {y0 + 1.5:.12g} 0">'
                f'<joint name="ms{i}x" type="slide" axis="1 0 0" stiffness="{p.mesh_anchor_stiffness:.12g}" '
                f'damping="{p.mesh_damping:.12g}"/>'
                f'<joint name="ms{i}y" type="slide" axis="0 1 0" stiffness="{p.mesh_anchor_stiffness:.12g}" '
                f'damping="{p.mesh_damping:.12g}"/>'
                f'<inertial pos="0 0 0" mass="{p.mesh_mass:.12g}" diaginertia="1e-5 1e-5 1e-5"/>'
                f'<geom type="sphere" size="0.04" rgba="0.5 0.5 0.5 1"/></body>'
            )
        tendons = []
        if p.mesh_coupling_stiffness > 0:
            for i, j in MESH_EDGES:
                for ax in "xy":
                    tendons.append(
                        f'<fixed name="spring{i}{j}{ax}" stiffness="{p.mesh_coupling_stiffness:.12g}" springlength="0">'
                        f'<joint joint="ms{i}{ax}" coef="1"/><joint joint="ms{j}{ax}" coef="-1"/></fixed>'
                    )
        return (
            '<mujoco model="augmented_pendulum"><compiler angle="radian"/>'
            f'<option timestep="{dt:.12g}" integrator="RK4" gravity="0 0 {-p.gravity:.12g}">'
            '<flag contact="disable" energy="enable"/></option>'
            "<default><geom contype=\"0\" conaffinity=\"0\"/></default>"
            f"<worldbody>{link(0)}{''.join(bodies)}</worldbody>"
            f"<tendon>{''.join(tendons)}</tendon></mujoco>"
        )

    def _model(self, dt: float) -> mujoco.MjModel:
        if dt not in self._models:
            self._models[dt] = mujoco.MjModel.from_xml_string(self.mjcf(dt))
        return self._models[dt]

    # ------------------------------------------------------------------ augmented dynamics
    def mass_matrix_aug(self, q_aug: np.ndarray) -> np.ndarray:
        """M_aug(q_aug), (..., 15) -> (..., 15, 15)."""
        a = self._check_aug(q_aug)
        theta = a[..., :3] @ _T.T
        out = np.zeros(a.shape[:-1] + (self.n, self.n))
        m_abs = self._A * np.cos(theta[..., :, None] - theta[..., None, :])
        out[..., :3, :3] = _T.T @ m_abs @ _T
        out[..., 3:, 3:] = self._M_mesh
        return out

    def coriolis_aug(self, q_aug: np.ndarray, qd_aug: np.ndarray) -> np.ndarray:
        """Christoffel Coriolis matrix C_aug(q_aug, qd_aug), (..., 15) x 2 -> (..., 15, 15).

        For M_abs = A_ij cos(theta_i - theta_j) the Christoffel symbols give
        C_abs,ij = A_ij sin(theta_i - theta_j) theta_dot_j; the mesh is linear (C = 0).
        """
        a = self._check_aug(q_aug)
        ad = self._check_aug(qd_aug, "qd_aug")
        theta = a[..., :3] @ _T.T
        thetad = ad[..., :3] @ _T.T
        s = self._A * np.sin(theta[..., :, None] - theta[..., None, :])
        out = np.zeros(np.broadcast_shapes(a.shape, ad.shape)[:-1] + (self.n, self.n))
        out[..., :3, :3] = _T.T @ (s * thetad[..., None, :]) @ _T
        return out

    def gravity_aug(self, q_aug: np.ndarray) -> np.ndarray:
        """Potential forces g_aug = dV/dq_aug (gravity on the pendulum, springs on the mesh), (..., 15)."""
        a = self._check_aug(q_aug)
        theta = a[..., :3] @ _T.T
        out = np.empty(a.shape)
        out[..., :3] = (self.params.gravity * self._b * np.sin(theta)) @ _T
        out[..., 3:] = a[..., 3:] @ self.mesh_stiffness
        return out

    def damping_aug(self, q_aug: np.ndarray) -> np.ndarray:
        """Joint damping D_aug (constant diagonal), (..., 15) -> (..., 15, 15)."""
        a = self._check_aug(q_aug)
        return np.broadcast_to(self._D, a.shape[:-1] + (self.n, self.n)).copy()

    def potential_aug(self, q_aug: np.ndarray) -> np.ndarray:
        """V(q_aug): gravity (zero with the pendulum horizontal at the hinge) plus spring energy, (...,)."""
        a = self._check_aug(q_aug)
        theta = a[..., :3] @ _T.T
        v_pend = -self.params.gravity * np.sum(self._b * np.cos(theta), axis=-1)
        v_mesh = 0.5 * np.einsum("...i,ij,...j->...", a[..., 3:], self.mesh_stiffness, a[..., 3:])
        return v_pend + v_mesh

    def energy_aug(self, q_aug: np.ndarray, qd_aug: np.ndarray) -> np.ndarray:
        """Total energy 1/2 qd^T M qd + V in augmented coordinates, (...,)."""
        ad = self._check_aug(qd_aug, "qd_aug")
        m = self.mass_matrix_aug(q_aug)
        return 0.5 * np.einsum("...i,...ij,...j->...", ad, m, ad) + self.potential_aug(q_aug)

    def forward_dynamics_aug(self, q_aug: np.ndarray, qd_aug: np.ndarray, tau_aug: np.ndarray) -> np.ndarray:
        """qdd_aug = M^-1 (tau_aug - (C + D) qd - g) in augmented coordinates (eq. equationsofmotion)."""
        ad = self._check_aug(qd_aug, "qd_aug")
        tau = self._check_aug(tau_aug, "tau_aug")
        m = self.mass_matrix_aug(q_aug)
        rhs = tau - mv(self.coriolis_aug(q_aug, ad) + self._D, ad) - self.gravity_aug(q_aug)
        return np.linalg.solve(m, rhs[..., None])[..., 0]

    # ------------------------------------------------------------------ observed dynamics
    def dynamics_terms(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(M, C, g, D) in observed coordinates at (q, qd), sharing one evaluation of h^-1 and dh."""
        q = as_state(q, self.n, "q")
        qd = as_state(qd, self.n, "qd")
        a = self.h_inv(q)
        jinv = np.linalg.inv(self._dh(a))
        ad = mv(jinv, qd)
        m_aug = self.mass_matrix_aug(a)
        jinv_t = transpose(jinv)
        mass = jinv_t @ m_aug @ jinv
        jdot = transpose(self._d2h(a[..., None, :], ad[..., None, :], np.eye(self.n)))
        cor = jinv_t @ (self.coriolis_aug(a, ad) - m_aug @ jinv @ jdot) @ jinv
        grav = mv(jinv_t, self.gravity_aug(a))
        damp = jinv_t @ self._D @ jinv
        return mass, cor, grav, damp

    def feedforward(self, q: np.ndarray, qd: np.ndarray, qd_d: np.ndarray, qdd_d: np.ndarray) -> np.ndarray:
        """PD+ feedforward M(q) qdd_d + (C(q, qd) + D(q)) qd_d + g(q) (eq. pd_ff_controllaw), (..., 15).

        Evaluated through the augmented model without forming the observed matrices:
        with J = dh, v = J^-1 qd_d, it is J^-T [M_aug J^-1 (qdd_d - d2h[qd_aug, v]) + (C_aug + D_aug) v + g_aug].
        """
        q = as_state(q, self.n, "q")
        qd = as_state(qd, self.n, "qd")
        qd_d = as_state(qd_d, self.n, "qd_d")
        qdd_d = as_state(qdd_d, self.n, "qdd_d")
        a = self.h_inv(q)
        jinv = np.linalg.inv(self._dh(a))
        ad = mv(jinv, qd)
        v = mv(jinv, qd_d)
        acc = mv(jinv, qdd_d - self._d2h(a, ad, v))
        rhs = mv(self.mass_matrix_aug(a), acc) + mv(self.coriolis_aug(a, ad) + self._D, v) + self.gravity_aug(a)
        return mv(transpose(jinv), rhs)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) = dh^-T M_aug dh^-1 in observed coordinates, (..., 15) -> (..., 15, 15)."""
        a = self.h_inv(q)
        jinv = np.linalg.inv(self._dh(a))
        return transpose(jinv) @ self.mass_matrix_aug(a) @ jinv

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Christoffel Coriolis matrix C(q, qd) in observed coordinates, (..., 15, 15)."""
        return self.dynamics_terms(q, qd)[1]

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Potential forces g(q) = dV/dq = dh^-T g_aug in observed coordinates, (..., 15)."""
        a = self.h_inv(q)
        jinv = np.linalg.inv(self._dh(a))
        return mv(transpose(jinv), self.gravity_aug(a))

    def damping(self, q: np.ndarray) -> np.ndarray:
        """Damping D(q) = dh^-T D_aug dh^-1 in observed coordinates, (..., 15, 15)."""
        a = self.h_inv(q)
        jinv = np.linalg.inv(self._dh(a))
        return transpose(jinv) @ self._D @ jinv

    def potential(self, q: np.ndarray) -> np.ndarray:
        """V(q) = V_aug(h^-1(q)), (...,)."""
        return self.potential_aug(self.h_inv(q))

    def energy(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Total energy E(q, qd) (coordinate invariant), (...,)."""
        return self.energy_aug(*self.to_aug(q, qd))

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """qdd in observed coordinates for a generalized force ``tau`` in q-coordinates, (..., 15).

        qdd_aug solves eq. equationsofmotion with the force dh^T tau; qdd = dh qdd_aug + d2h[qd_aug, qd_aug].
        """
        tau = as_state(tau, self.n, "tau")
        a, ad = self.to_aug(q, qd)
        j = self._dh(a)
        add = self.forward_dynamics_aug(a, ad, mv(transpose(j), tau))
        return mv(j, add) + self._d2h(a, ad, ad)

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """tau = M qdd + (C + D) qd + g in observed coordinates, (..., 15)."""
        qdd = as_state(qdd, self.n, "qdd")
        mass, cor, grav, damp = self.dynamics_terms(q, qd)
        return mv(mass, qdd) + mv(cor + damp, np.asarray(qd, dtype=float)) + grav

    # ------------------------------------------------------------------ kinematics
    def joint_positions(self, q_pend: np.ndarray) -> np.ndarray:
        """Planar positions (x, z) of the hinge, the two elbows and the tip, (..., 3) -> (..., 4, 2)."""
        qp = as_state(q_pend, 3, "q_pend")
        theta = qp @ _T.T
        steps = np.stack([np.sin(theta), -np.cos(theta)], axis=-1) * self.link_lengths[:, None]
        zero = np.zeros(qp.shape[:-1] + (1, 2))
        return np.concatenate([zero, np.cumsum(steps, axis=-2)], axis=-2)

    def end_effector(self, q_pend: np.ndarray) -> np.ndarray:
        """Tip position (x, z) of the pendulum, (..., 3) -> (..., 2)."""
        return self.joint_positions(q_pend)[..., -1, :]

    def end_effector_jacobian(self, q_pend: np.ndarray) -> np.ndarray:
        """d(x, z)/d q_pend, (..., 3) -> (..., 2, 3)."""
        qp = as_state(q_pend, 3, "q_pend")
        theta = qp @ _T.T
        j_abs = np.stack([self.link_lengths * np.cos(theta), self.link_lengths * np.sin(theta)], axis=-2)
        return j_abs @ _T

    def end_effector_jacobian_dot(self, q_pend: np.ndarray, qd_pend: np.ndarray) -> np.ndarray:
        """Time derivative of the tip Jacobian along qd_pend, (..., 3) x 2 -> (..., 2, 3)."""
        qp = as_state(q_pend, 3, "q_pend")
        qdp = as_state(qd_pend, 3, "qd_pend")
        theta, thetad = qp @ _T.T, qdp @ _T.T
        l_ = self.link_lengths
        jd_abs = np.stack([-l_ * np.sin(theta) * thetad, l_ * np.cos(theta) * thetad], axis=-2)
        return jd_abs @ _T

    # ------------------------------------------------------------------ simulation
    def initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """The hanging rest state (q, qd) = (h(0), 0), observed coordinates (15,) each."""
        return self.h(np.zeros(self.n)), np.zeros(self.n)

    def simulate(
        self,
        controller: Controller | None = None,
        duration: float = 5.0,
        initial: tuple[np.ndarray, np.ndarray] | None = None,
        dt: float = DT,
        progress: bool = False,
    ) -> Trajectory:
        """Simulate in MuJoCo (augmented coordinates, RK4) from the observed state ``initial`` = (q0, qd0)
        (default :meth:`initial_state`), the :class:`rolnn.systems.base.System` protocol.

        ``controller(t, q, qd) -> tau`` (q-coordinates, held over each step) is applied as dh^T tau;
        ``None`` means unforced. Returns ``round(duration / dt)`` samples, in q-coordinates, with the
        augmented run alongside.
        """
        q0, qd0 = initial if initial is not None else self.initial_state()
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration}")
        if not (math.isfinite(dt) and 0 < dt <= 0.01):
            raise ValueError(f"dt must lie in (0, 0.01] s, got {dt}")
        q0 = as_state(q0, self.n, "q0", batch=False)
        qd0 = as_state(qd0, self.n, "qd0", batch=False)
        n_steps = max(1, int(round(duration / dt)))
        model = self._model(dt)
        data = mujoco.MjData(model)
        a0, ad0 = self.to_aug(q0, qd0)
        data.qpos[:] = a0
        data.qvel[:] = ad0
        n = self.n
        aa = np.empty((n_steps, n))
        aad = np.empty((n_steps, n))
        aadd = np.empty((n_steps, n))
        taus = np.zeros((n_steps, n))
        qs = np.empty((n_steps, n))
        qds = np.empty((n_steps, n))
        forward, rk4 = mujoco.mj_forward, mujoco.mj_RungeKutta
        steps = tqdm(range(n_steps), desc="simulate", leave=False) if progress else range(n_steps)
        for k in steps:
            a = data.qpos.copy()
            ad = data.qvel.copy()
            if not (math.isfinite(a.sum()) and math.isfinite(ad.sum())):
                raise Diverged(f"simulation diverged at t = {k * dt:.4f} s (NaN/Inf state); lower the gains or dt")
            aa[k], aad[k] = a, ad
            if controller is not None:
                q, j = self._h_dh(a)
                qd = j @ ad
                qs[k], qds[k] = q, qd
                tau = _controller_output(controller(k * dt, q, qd), n, k * dt)
                taus[k] = tau
                data.qfrc_applied[:] = tau @ j
            forward(model, data)
            aadd[k] = data.qacc
            rk4(model, data, 4)
        j_all = self._dh(aa)
        if controller is None:
            qs = self._h(aa)
            qds = mv(j_all, aad)
        qdd = mv(j_all, aadd) + self._d2h(aa, aad, aad)
        t = np.arange(n_steps) * dt
        return Trajectory(t=t, q=qs, qd=qds, qdd=qdd, tau=taus, q_aug=aa, qd_aug=aad, qdd_aug=aadd)
