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
from rolnn.control.base import Controller, as_state, stack_controllers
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
        augmented run alongside. Raises :class:`rolnn.control.Diverged` when the loop diverges.
        """
        initial = initial if initial is not None else self.initial_state()
        (traj,), (why,) = self._simulate([controller], duration, [initial], dt, progress)
        if traj is None:
            raise Diverged(why)
        return traj

    def simulate_many(self, controllers: list[Controller | None], duration: float,
                      initials: list[tuple[np.ndarray, np.ndarray]], dt: float = DT, progress: bool = False
                      ) -> tuple[list[Trajectory | None], list[str]]:
        """K closed loops stepped together (the trials of an experiment): trial i runs ``controllers[i]`` from
        ``initials[i]``, exactly as :meth:`simulate` runs it alone (each in its own MuJoCo data), but the
        controllers, where they stack (:func:`rolnn.control.base.stack_controllers`: one class, one model), are
        evaluated for all trials in one batched call, and the observation map once for all (measured: ~3x
        fewer seconds per trial for the RO-LNN law at K = 10). Returns the trajectories (None for a trial whose
        loop diverged) and, per trial, why it diverged ("" if it did not)."""
        if len(controllers) != len(initials):
            raise ValueError(f"{len(controllers)} controllers for {len(initials)} initial states")
        if not controllers:
            raise ValueError("simulate_many needs at least one trial")
        return self._simulate(list(controllers), duration, list(initials), dt, progress)

    def _simulate(self, controllers: list, duration: float, initials: list, dt: float, progress: bool
                  ) -> tuple[list[Trajectory | None], list[str]]:
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {duration}")
        if not (math.isfinite(dt) and 0 < dt <= 0.01):
            raise ValueError(f"dt must lie in (0, 0.01] s, got {dt}")
        n, kk = self.n, len(controllers)
        n_steps = max(1, int(round(duration / dt)))
        model = self._model(dt)
        datas = []
        for q0, qd0 in initials:
            q0 = as_state(q0, n, "q0", batch=False)
            qd0 = as_state(qd0, n, "qd0", batch=False)
            data = mujoco.MjData(model)
            data.qpos[:], data.qvel[:] = self.to_aug(q0, qd0)
            datas.append(data)
        forced = [c is not None for c in controllers]
        if any(forced) and not all(forced):
            raise ValueError("simulate_many: all trials forced or all unforced, not a mix")
        forced = forced[0]
        law = stack_controllers(controllers) if forced and kk > 1 else None
        aa, aad, aadd = np.empty((kk, n_steps, n)), np.empty((kk, n_steps, n)), np.empty((kk, n_steps, n))
        taus, qs, qds = np.zeros((kk, n_steps, n)), np.empty((kk, n_steps, n)), np.empty((kk, n_steps, n))
        why = [""] * kk
        live = np.arange(kk)
        rows = slice(None)  # the live trials' rows of the buffers: all of them until one diverges
        forward, rk4 = mujoco.mj_forward, mujoco.mj_RungeKutta
        steps = tqdm(range(n_steps), desc="simulate", leave=False) if progress else range(n_steps)
        for k in steps:
            t = k * dt
            a = np.array([datas[i].qpos for i in live])
            ad = np.array([datas[i].qvel for i in live])
            if not math.isfinite(a.sum() + ad.sum()):
                bad = ~(np.isfinite(a).all(axis=1) & np.isfinite(ad).all(axis=1))
                for i in live[bad]:
                    why[i] = f"simulation diverged at t = {t:.4f} s (NaN/Inf state); lower the gains or dt"
                live, a, ad = live[~bad], a[~bad], ad[~bad]
                rows = live
                if not live.size:
                    break
            aa[rows, k], aad[rows, k] = a, ad
            if forced:
                q, j = self._h_dh(a)
                qd = (j @ ad[:, :, None])[:, :, 0]
                qs[rows, k], qds[rows, k] = q, qd
                tau, failed = self._forces(controllers, law, t, q, qd, live)
                if failed is not None:
                    keep = np.array([not f for f in failed], dtype=bool)
                    for row in np.flatnonzero(~keep):
                        why[live[row]] = failed[row]
                    live, tau, j = live[keep], tau[keep], j[keep]
                    rows = live
                    if not live.size:
                        break
                taus[rows, k] = tau
                force = (tau[:, None, :] @ j)[:, 0]
            for row, i in enumerate(live):
                data = datas[i]
                if forced:
                    data.qfrc_applied[:] = force[row]
                forward(model, data)
                aadd[i, k] = data.qacc
                rk4(model, data, 4)
        out = []
        t_grid = np.arange(n_steps) * dt
        for i in range(kk):
            if why[i]:
                out.append(None)
                continue
            j_all = self._dh(aa[i])
            q_i, qd_i = (qs[i], qds[i]) if forced else (self._h(aa[i]), mv(j_all, aad[i]))
            qdd = mv(j_all, aadd[i]) + self._d2h(aa[i], aad[i], aad[i])
            out.append(Trajectory(t=t_grid, q=q_i, qd=qd_i, qdd=qdd, tau=taus[i], q_aug=aa[i], qd_aug=aad[i],
                                  qdd_aug=aadd[i]))
        return out, why

    def _forces(self, controllers: list, law: object, t: float, q: np.ndarray, qd: np.ndarray, live: np.ndarray
                ) -> tuple[np.ndarray, list[str] | None]:
        """The forces (R, n) of the live trials and, if a controller failed, per row why ("" where it did not;
        None when none failed): by the batched law (a NaN row: that loop diverged), else one controller at a time
        (its Diverged)."""
        n = self.n
        if law is not None:
            tau = np.asarray(law(t, q, qd, live))
            if tau.dtype.kind not in "biuf" or tau.shape != (len(live), n):
                raise ValueError(f"batched controller returned {tau.dtype} of shape {tau.shape} at t = {t:.4f} s; "
                                 f"it must return a real array of shape ({len(live)}, {n})")
            tau = tau.astype(np.float64, copy=False)
            if math.isfinite(tau.sum()):
                return tau, None
            bad = ~np.isfinite(tau).all(axis=1)
            return tau, [f"controller returned a non-finite force at t = {t:.4f} s (the closed loop diverged)"
                         if b else "" for b in bad]
        tau = np.empty((len(live), n))
        failed = None
        for row, i in enumerate(live):
            try:
                tau[row] = _controller_output(controllers[i](t, q[row], qd[row]), n, t)
            except Diverged as exc:
                failed = failed or [""] * len(live)
                failed[row] = str(exc)
                tau[row] = np.nan
        return tau, failed
