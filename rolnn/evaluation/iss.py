"""Thm. latentISS measured on closed-loop runs: the latent error against the ISS tube of the theorem, with the
disturbances Delta_theta and Delta_perp along the run.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from rolnn.core.latent import encode_reference
from rolnn.core.model import ROLNN
from rolnn.evaluation.checks import nominal_latent_terms

if TYPE_CHECKING:
    from rolnn.systems.base import ExactModel


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.tensor(np.asarray(x, dtype=np.float64))


def iss_measurement(model: ROLNN, system: ExactModel, traj: object, reference: object, kp: np.ndarray, kd: np.ndarray,
                    stride: int = 10, xi: float = 0.5) -> dict:
    """Thm. latentISS measured along one closed-loop run of the RO-LNN controller (every ``stride`` samples):
    the latent error x = (e, ed), the disturbance Delta = Mc edd + (Cc + Dc + Kd) ed + Kp e (the residual of
    eq. latent_closed_loop_dyns with the nominal pullback parameters), its part Delta_theta
    (eq. delta_check_parameter_convergence_disturbance) and Delta_perp = Delta - Delta_theta; the constants of
    Cor. latent_system_converges and Thm. latentISS on the visited states (epsilon = half its admissible
    bound, the given xi), and the ISS tube c exp(-(1 - xi) lambda t) |x(0)| + gamma |Delta|_inf."""
    idx = np.arange(0, len(traj), stride)
    q, qd, qdd = traj.q[idx], traj.qd[idx], traj.qdd[idx]
    with torch.no_grad():
        z, drho, zd, d2 = model.ae.encode_jet(_t(q), _t(qd))
        zdd = ((drho @ _t(qdd)[..., None])[..., 0] + d2).numpy()
        z, zd = z.numpy(), zd.numpy()
        lnn = model.lnn
        terms = lnn.terms(_t(z), _t(zd))
        m_l, dm_l = lnn.mass_derivatives(_t(z))
        c_l = lnn.coriolis(_t(z), _t(zd)).numpy()
    z_d, zd_d, zdd_d = encode_reference(model, reference.q[idx], reference.qd[idx], reference.qdd[idx])
    e, ed, edd = z - z_d, zd - zd_d, zdd - zdd_d
    nom = nominal_latent_terms(model, system, z, zd)
    mv = lambda a, b: (a @ b[..., None])[..., 0]  # noqa: E731
    kp, kd = np.asarray(kp, dtype=float), np.asarray(kd, dtype=float)
    delta = mv(nom["M"], edd) + mv(nom["C"] + nom["D"] + kd, ed) + mv(kp, e)
    d_l = terms["D"].numpy()
    delta_theta = (mv(m_l.numpy() - nom["M"], zdd_d) + mv(c_l - nom["C"] + d_l - nom["D"], zd_d)
                   + terms["g"].numpy() - nom["g"])
    x = np.concatenate([e, ed], axis=-1)
    t = traj.t[idx]
    # constants on the visited states; epsilon is scanned below its admissible bound for the largest rate
    lam_m = np.linalg.eigvalsh(nom["M"])
    eps_max = np.sqrt(np.linalg.eigvalsh(kp).min() / lam_m[:, -1].max())
    dd = e.shape[-1]

    def constants(eps: float) -> tuple[float, float, float]:
        theta = np.block([[np.broadcast_to(kp, nom["M"].shape), eps * nom["M"]], [eps * nom["M"], nom["M"]]])
        lam_t = np.linalg.eigvalsh(theta)
        off = 0.5 * eps * (kd + nom["D"] - nom["C"])
        hmat = np.block([[np.broadcast_to(eps * kp, nom["M"].shape), off],
                         [np.swapaxes(off, -1, -2), kd + nom["D"] - eps * nom["M"]]])
        lam_h = np.linalg.eigvalsh(0.5 * (hmat + np.swapaxes(hmat, -1, -2)))
        return float(lam_t[:, 0].min()), float(lam_t[:, -1].max()), float(lam_h[:, 0].min())

    best = None
    for eps in eps_max * np.geomspace(1e-4, 0.99, 60):
        v1, v2, v1p = constants(eps)
        if v1 > 0 and v1p > 0 and (best is None or v1p / v2 > best[3] / best[2]):
            best = (eps, v1, v2, v1p)
    if best is None:
        eps = 0.5 * eps_max
        v1, v2, v1p = constants(eps)
    else:
        eps, v1, v2, v1p = best
    out = {"t": t, "x_norm": np.linalg.norm(x, axis=-1), "delta": np.linalg.norm(delta, axis=-1),
           "delta_theta": np.linalg.norm(delta_theta, axis=-1),
           "delta_perp": np.linalg.norm(delta - delta_theta, axis=-1),
           "constants": {"epsilon": float(eps), "xi": xi, "v1": v1, "v2": v2, "v1_prime": v1p, "d": dd}}
    if v1p <= 0 or v1 <= 0:
        out["constants"]["computable"] = False
        return out
    lam = 0.5 * v1p / v2
    c = np.sqrt(v2 / v1)
    eta = np.sqrt(1 + eps**2)
    gamma = c * eta / (4 * xi * lam * v2) * np.sqrt(xi / (1 - xi))
    tube = c * np.exp(-(1 - xi) * lam * (t - t[0])) * out["x_norm"][0] + gamma * out["delta"].max()
    out["constants"].update({"computable": True, "lambda": float(lam), "c": float(c), "eta": float(eta),
                             "gamma": float(gamma)})
    out["tube"] = tube
    out["held"] = bool(np.all(out["x_norm"] <= tube))
    out["max_ratio"] = float(np.max(out["x_norm"] / tube))
    return out


def iss_records(model: ROLNN, system: ExactModel, runs: dict, kp: np.ndarray, kd: np.ndarray
                ) -> tuple[list[dict], tuple | None]:
    """Thm. latentISS measured on closed-loop runs: ``runs`` maps a task name to an experiment result whose
    ``trajectories["rolnn"]`` and ``references`` are the RO-LNN runs (None: diverged). Per run a record (bound held,
    tightness, constants, the largest disturbances, |x| at the start and the end), and the first run with a tube
    (task, trial, measurement) for the figure (None if none)."""
    records, example = [], None
    for task, res in runs.items():
        for i, traj in enumerate(res.trajectories["rolnn"]):
            if traj is None:
                records.append({"task": task, "trial": i, "diverged": True})
                continue
            meas = iss_measurement(model, system, traj, res.references[i], np.diag(kp), np.diag(kd))
            records.append({"task": task, "trial": i, "diverged": False,
                            **{k: meas[k] for k in ("held", "max_ratio") if k in meas},
                            "constants": meas["constants"], "delta_max": float(meas["delta"].max()),
                            "delta_theta_max": float(meas["delta_theta"].max()),
                            "delta_perp_max": float(meas["delta_perp"].max()),
                            "x0": float(meas["x_norm"][0]), "x_final": float(meas["x_norm"][-1])})
            if example is None and "tube" in meas:
                example = (task, i, meas)
    return records, example


def iss_table(records: list[dict]) -> str:
    """Markdown: one row per finished run of :func:`iss_records`."""
    def tail(r: dict) -> str:
        c = r["constants"]
        if not c.get("computable"):
            return "H not SPD | - | - | - |"
        return f"{c['lambda']:.2e} | {c['gamma']:.3g} | {'yes' if r['held'] else 'NO'} | {r['max_ratio']:.1e} |"

    rows = "\n".join(f"| {r['task']} {r['trial']} | {r['x0']:.2f} -> {r['x_final']:.2f} | {r['delta_theta_max']:.3g} | "
                     f"{r['delta_perp_max']:.3g} | " + tail(r) for r in records if not r["diverged"])
    return ("| run | \\|x\\| start -> end | max \\|Delta_theta\\| | max \\|Delta_perp\\| | lambda | gamma | "
            "bound held | max \\|x\\| / bound |\n|---|---|---|---|---|---|---|---|\n" + rows)
