"""The pendulum's test problems (paper Sec. experiments:pendulum): random set points, task-space circles drawn
inside the training data (its joint box and the model's latent box), and the reference projected onto the learned
submanifold. Used by the experiments (:mod:`rolnn.systems.pendulum.experiments`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from rolnn.control import SineReference, TabulatedReference
from rolnn.core.latent import encode_reference
from rolnn.core.model import ROLNN
from rolnn.core.training import DT
from rolnn.evaluation import latent_coverage
from rolnn.systems.pendulum.config import CIRCLES, CircleRanges, SamplingRanges
from rolnn.systems.pendulum.data import Dataset
from rolnn.systems.pendulum.mechanics import AugmentedPendulum
from rolnn.systems.pendulum.tasks import circle, ik_posture, observed_from_aug, sine_block, task_space_to_joints


def regulation_problems(n_trials: int, seed: int, n_steps: int, system: AugmentedPendulum
                        ) -> list[tuple[np.ndarray, np.ndarray, TabulatedReference]]:
    """Sec. experiments:pendulum: q0 ~ U(-pi/2, pi/2), q_d ~ U(-pi, pi) on the pendulum, q0 ~ U(-0.01, 0.01),
    q_d ~ U(-0.015, 0.015) on the mesh (augmented coordinates), at rest."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_trials):
        a0 = np.concatenate([rng.uniform(-np.pi / 2, np.pi / 2, 3), rng.uniform(-0.01, 0.01, 12)])
        a_d = np.concatenate([rng.uniform(-np.pi, np.pi, 3), rng.uniform(-0.015, 0.015, 12)])
        q_d = np.broadcast_to(system.h(a_d), (n_steps, 15))
        zero = np.zeros((n_steps, 15))
        out.append((system.h(a0), np.zeros(15), TabulatedReference(DT, q_d, zero, zero)))
    return out


def sample_circle(rng: np.random.Generator, reach: float, ranges: CircleRanges = CIRCLES
                  ) -> tuple[np.ndarray, float, float]:
    """A circle in the paper's ranges (``CIRCLES``: centre x in [0.5, 1] m, z in [-1, 1] m, radius
    [0.25, 0.8] m, 0.5-3 Hz), redrawn until it lies inside the workspace (|centre| + r <= margin * reach and
    |centre| - r >= 0.2 m; the paper's ranges reach beyond our arm). Returns centre (2,), radius, frequency."""
    for _ in range(10_000):
        centre = np.array([rng.uniform(*ranges.centre_x), rng.uniform(*ranges.centre_z)])
        radius = rng.uniform(*ranges.radius)
        freq = rng.uniform(*ranges.frequency)
        if np.linalg.norm(centre) + radius <= ranges.reach_margin * reach and np.linalg.norm(centre) - radius >= 0.2:
            return centre, radius, freq
    raise RuntimeError("could not sample a reachable circle")


@dataclass(frozen=True)
class JointBox:
    """Per-joint range of the pendulum's positions [rad] and speeds [rad/s] (augmented coordinates) in a data
    set: where a learned model has seen the pendulum. Arrays (3,)."""

    q_lo: np.ndarray
    q_hi: np.ndarray
    qd_lo: np.ndarray
    qd_hi: np.ndarray

    @classmethod
    def of(cls, q_pend: np.ndarray, qd_pend: np.ndarray) -> JointBox:
        """The box of samples q_pend, qd_pend (..., 3)."""
        q, qd = np.asarray(q_pend).reshape(-1, 3), np.asarray(qd_pend).reshape(-1, 3)
        return cls(q.min(0), q.max(0), qd.min(0), qd.max(0))

    @classmethod
    def of_data(cls, ds: Dataset) -> JointBox:
        """The box of a data set's pendulum joints (augmented coordinates)."""
        return cls.of(ds.q_aug[..., :3], ds.qd_aug[..., :3])

    def inside(self, q_pend: np.ndarray, qd_pend: np.ndarray) -> np.ndarray:
        """Per sample, whether every joint position and speed lies in the box: (T, 3) x 2 -> (T,) bool."""
        return np.all((q_pend >= self.q_lo) & (q_pend <= self.q_hi) & (qd_pend >= self.qd_lo) & (qd_pend <= self.qd_hi),
                      axis=-1)


@dataclass(frozen=True)
class LatentBox:
    """The per-axis [0.5, 99.5] percentile box of a model's training latents z = rho(q) and the 99.5th
    percentile of their speeds |d rho qd| (rolnn.evaluation.latent_coverage): where the learned terms were fitted."""

    model: ROLNN
    q_train: np.ndarray
    qd_train: np.ndarray

    @classmethod
    def of(cls, model: ROLNN, ds: Dataset, n_per_run: int = 500) -> LatentBox:
        """The box of ``model`` over the data set ``ds`` (``n_per_run`` samples per run; the chapters use the
        paper-scale training set, ``PendulumSetup.paper_train``)."""
        step = max(1, ds.q.shape[1] // n_per_run)
        return cls(model, ds.q[:, ::step].reshape(-1, ds.q.shape[-1]), ds.qd[:, ::step].reshape(-1, ds.q.shape[-1]))

    def fraction_outside(self, q: np.ndarray, qd: np.ndarray, every: int = 10) -> float:
        """The fraction of the states q, qd (T, n) (every ``every``-th) outside the latent box or faster than it."""
        cov = latent_coverage(self.model, self.q_train, self.qd_train, q[::every], qd[::every])
        return 1.0 if cov["max_speed_over_train"] > 1.0 else cov["fraction_outside"]


def draw_tracking_circle(rng: np.random.Generator, system: AugmentedPendulum, t: np.ndarray, box: JointBox,
                         ranges: CircleRanges = CIRCLES) -> dict:
    """A tracking circle of the paper's ranges whose joint-space reference stays inside the training data:
    circles (sample_circle) are mapped to joint space (IK from the posture nearest the hanging one, with the
    null-space posture term of ``ranges``) and redrawn while any reference state leaves ``box``.
    Returns centre, radius, frequency, the task path x (T, 2), the joint reference p, pd, pdd (T, 3) each and
    ``rejected``, the number of circles redrawn before this one."""
    reach = float(np.sum(system.link_lengths))
    for rejected in range(ranges.max_draws):
        centre, radius, freq = sample_circle(rng, reach, ranges)
        x, xd, xdd = circle(t, centre, radius, freq)
        p, pd, pdd = task_space_to_joints(system, x, xd, xdd, q_init=ik_posture(system, x[0]),
                                          posture_gain=ranges.posture_gain)
        if bool(np.all(np.isfinite(p)) and box.inside(p, pd).all()):
            return {"centre": centre.tolist(), "radius": radius, "frequency": freq, "task_path": x,
                    "joints": (p, pd, pdd), "rejected": rejected}
    raise RuntimeError(f"no circle of {ranges} stayed inside the training data in {ranges.max_draws} draws: widen "
                       "the data (rolnn.systems.pendulum.config.TRAIN_SET) or raise CircleRanges.max_draws")


def tracking_problems(n_trials: int, seed: int, n_steps: int, system: AugmentedPendulum, box: JointBox,
                      ranges: CircleRanges = CIRCLES, latent_box: LatentBox | None = None
                      ) -> tuple[list[tuple[np.ndarray, np.ndarray, TabulatedReference]], list[dict]]:
    """Task-space circles for the pendulum tip (draw_tracking_circle: inside ``box``, the chapters' the paper-scale
    training data's joint box) and random sines on the mesh, in augmented coordinates, mapped to observed
    ones; each run starts on its reference. With ``latent_box`` a reference is also drawn again while more than
    ``ranges.max_latent_outside`` of its states leave the tracked model's latent box. The circle records keep
    their counts: ``rejected`` (joint range) and ``rejected_latent`` (latent box)."""
    rng = np.random.default_rng(seed)
    r = SamplingRanges()
    t = np.arange(n_steps) * DT
    out, circles = [], []
    for _ in range(n_trials):
        rejected, rejected_latent = 0, 0
        while True:
            c = draw_tracking_circle(rng, system, t, box, ranges)
            rejected += c["rejected"]
            p, pd, pdd = c.pop("joints")
            amp = rng.uniform(*r.sine_amp_ms, 12)
            f = rng.uniform(*r.sine_freq_ms, 12)
            q0_ms = rng.uniform(-r.q_ms0, r.q_ms0, 12)
            phase = SineReference.through(q0_ms, amp, f).phase
            m, md, mdd = sine_block(t, amp, f, phase)
            a, ad, add = np.hstack([p, m]), np.hstack([pd, md]), np.hstack([pdd, mdd])
            q, qd, qdd = observed_from_aug(system, a, ad, add)
            outside = latent_box.fraction_outside(q, qd) if latent_box is not None else 0.0
            if outside <= ranges.max_latent_outside:
                break
            rejected_latent += 1
            if rejected + rejected_latent >= ranges.max_draws:
                raise RuntimeError(f"no circle stayed inside the model's latent box in {ranges.max_draws} draws "
                                   "(raise CircleRanges.max_draws or max_latent_outside)")
        ref = TabulatedReference(DT, q, qd, qdd)
        out.append((q[0].copy(), qd[0].copy(), ref))
        circles.append({**c, "rejected": rejected, "rejected_latent": rejected_latent, "latent_outside": outside})
    return out, circles


def reference_sampling_summary(circles: list[dict]) -> dict[str, float | int]:
    """How many circles were drawn to get the accepted ones: accepted, rejected for the joint range, for the
    latent box, and the rejection rate."""
    joint = int(sum(c["rejected"] for c in circles))
    latent = int(sum(c.get("rejected_latent", 0) for c in circles))
    drawn = joint + latent + len(circles)
    return {"accepted": len(circles), "rejected": joint + latent, "rejected_joint_range": joint,
            "rejected_latent_box": latent, "rejection_rate": (joint + latent) / drawn if circles else float("nan")}


def project_reference(model: ROLNN, ref: TabulatedReference) -> TabulatedReference:
    """The reference projected onto the learned submanifold:
    (phi(rho(q_d)), d phi zd_d, d phi zdd_d + d2phi[zd_d, zd_d])."""
    z, zd, zdd = encode_reference(model, ref.q, ref.qd, ref.qdd)
    with torch.no_grad():
        zt, zdt, zddt = (torch.as_tensor(x, dtype=torch.float64) for x in (z, zd, zdd))
        q, dphi, qd, d2 = model.ae.decode_jet(zt, zdt)
        qdd = (dphi @ zddt[..., None])[..., 0] + d2
    return TabulatedReference(ref.dt, q.numpy(), qd.numpy(), qdd.numpy())


