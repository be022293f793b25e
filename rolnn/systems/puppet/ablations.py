"""Why does the learned actuation not predict the wrist? Short trainings that change one property of the puppet's
set-up each, scored with the checks of the learned input (issue: the puppet ablations).

- ``baseline``: today's paper-faithful set-up (the committed run at the same budget: its snapshot there);
- ``bar_observed`` (H1, what the model cannot see): the 3 bar points appended to q (360 coordinates), a deviation
  from the paper, which observes the puppet only (the robot knows its own wrist pose);
- ``horizon_100``, ``horizon_250`` (H2, too little signal per window): windows of 100 and 250 steps of 1 ms
  instead of 10, over 1/10 and 1/25 of the epochs (equal compute);
- ``native_100hz`` (the recording rate): the simulation recorded at 100 Hz instead of the camera's 4 Hz, both
  interpolated to the 1 ms training grid.

Each task trains resumably into ``data/ablations/puppet/<name>/`` (through Dask, as the sweep does) and is scored
by :func:`score`: the step-response cosines (:func:`~rolnn.systems.puppet.experiments.actuation_check`) from the
initial pose and the validation references' rest states, the open-loop prediction of the validation pulses
(:func:`~rolnn.systems.puppet.experiments.prediction_check`) and the validation regulation at the gain scale
chosen on them. The test references are never used here.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

from rolnn.core.model import ROLNN, ModelConfig, load_pretrained
from rolnn.core.training import TrainSettings, train
from rolnn.evaluation.claims import PREDICTIVE_COS
from rolnn.paths import project_root
from rolnn.systems.puppet.config import (
    PUPPET_KD_FULL_GRID,
    PUPPET_PREDICTION_HORIZONS,
    PUPPET_REGULATION,
    PuppetRegulationSettings,
)
from rolnn.systems.puppet.data import generate_puppet_dataset
from rolnn.systems.puppet.experiments import (
    actuation_check,
    actuation_summary,
    at_grid_edge,
    choose_gain_scale,
    latent_gains,
    prediction_check,
    reachable_references,
    regulation_summary,
    run_puppet_regulation,
)
from rolnn.systems.puppet.scene import Puppet
from rolnn.systems.puppet.training import PUPPET_MODEL, PUPPET_SETTINGS, make_puppet_windows

BUDGET = 1000 * 10
"""The training budget of every ablation, in epochs x window steps (the baseline: 1000 epochs of H = 10)."""


@dataclass(frozen=True)
class Ablation:
    """One change of the puppet's set-up: the recording rate [Hz], the window length H [steps] and whether q holds
    the bar points; the epochs follow from :data:`BUDGET` (equal compute). ``epochs`` overrides it (tests)."""

    name: str
    record_hz: float = 4.0
    horizon: int = 10
    observe_bar: bool = False
    seed: int = 0
    epochs: int | None = None
    n_windows: int = PUPPET_SETTINGS.n_windows

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"an ablation's name must be a plain identifier, got {self.name!r}")
        if not (self.record_hz > 0 and self.horizon >= 1 and self.n_windows >= 1):
            raise ValueError(f"ablation {self.name}: record_hz, horizon and n_windows must be positive")

    @property
    def n_epochs(self) -> int:
        return self.epochs if self.epochs is not None else max(1, BUDGET // self.horizon)

    def settings(self) -> TrainSettings:
        """The committed run's settings (PUPPET_SETTINGS) with this horizon, budget, seed and windows; snapshots
        at 0, 1/10, 1/2 and the end."""
        e = self.n_epochs
        return dataclasses.replace(PUPPET_SETTINGS, horizon=self.horizon, epochs=e, seed=self.seed,
                                   n_windows=self.n_windows, snapshots=tuple(sorted({0, max(1, e // 10), e // 2, e})))

    def model_config(self) -> ModelConfig:
        n = Puppet(observe_bar=self.observe_bar).n
        return dataclasses.replace(PUPPET_MODEL, dims=(n, *PUPPET_MODEL.dims[1:]), seed=self.seed)

    def key(self) -> str:
        """sha256 (16 hex digits) of everything that defines the task."""
        return hashlib.sha256(json.dumps(dataclasses.asdict(self), sort_keys=True).encode()).hexdigest()[:16]


ABLATIONS: dict[str, Ablation] = {a.name: a for a in (
    Ablation("baseline"),
    Ablation("bar_observed", observe_bar=True),
    Ablation("horizon_100", horizon=100),
    Ablation("horizon_250", horizon=250),
    Ablation("native_100hz", record_hz=100.0),
)}
"""The ablations of the issue; ``baseline`` is the committed run's training (its snapshot at the budget)."""


def default_root() -> Path:
    return project_root() / "data" / "ablations" / "puppet"


def data_for(ab: Ablation, progress: bool = False) -> object:
    """The command runs of an ablation (the default 18 runs of 10 s, at its rate, with or without the bar)."""
    return generate_puppet_dataset(record_hz=ab.record_hz, observe_bar=ab.observe_bar, progress=progress)


def train_task(ab: Ablation, root: str | Path, max_seconds: float | None = None, progress: bool = False
               ) -> tuple[ROLNN, list[dict]]:
    """Train (or resume) an ablation into ``root/<name>/`` (manifest ``root/MANIFEST.json``)."""
    s = ab.settings()
    out = Path(root) / ab.name
    windows = make_puppet_windows(data_for(ab), s.n_windows, s.horizon, s.dt, s.seed)
    return train(windows, out, s, ab.model_config(), max_seconds=max_seconds, manifest=Path(root) / "MANIFEST.json",
                 progress=progress, system={"name": "puppet", "ablation": dataclasses.asdict(ab)})


def validation_targets(puppet: Puppet, settings: PuppetRegulationSettings = PUPPET_REGULATION) -> list:
    """The validation references (``settings.validation_seed``), never the test ones."""
    return reachable_references(puppet, settings, seed=settings.validation_seed)


def score(model: ROLNN, ab: Ablation, settings: PuppetRegulationSettings = PUPPET_REGULATION,
          grid: tuple[float, ...] = PUPPET_KD_FULL_GRID) -> dict:
    """The checks of the learned input on validation data: step responses from the initial pose and the validation
    references' rest states (:func:`actuation_summary`), the open-loop prediction error of the validation pulses at
    each horizon against the motion, and the validation regulation (final distances [mm]) at the gain scale chosen
    on the same references from ``grid``. The gains of every ablation are designed over the same states, the 4 Hz
    recording (with the bar points where the model observes them). A check whose rollout blows up is recorded as
    ``{"diverged": message}`` (and the input is then not predictive)."""
    puppet = Puppet(observe_bar=ab.observe_bar)
    targets = validation_targets(puppet, settings)
    starts = [puppet.initial_state()] + [(x.qpos, x.qvel) for x in targets]
    out: dict = {"grid": list(grid)}
    try:
        out["actuation"] = actuation_summary(actuation_check(puppet, model, starts))
    except FloatingPointError as exc:
        out["actuation"] = {"diverged": str(exc)}
    try:
        seconds = min(settings.settle, max(PUPPET_PREDICTION_HORIZONS))
        pred = prediction_check(puppet, model, [x.command for x in targets], seconds)
        out["prediction"] = {"horizons_s": pred["horizons_s"].tolist(), "error_mm": pred["error_mm"].tolist(),
                             "motion_mm": pred["motion_mm"].tolist()}
    except FloatingPointError as exc:
        out["prediction"] = {"diverged": str(exc)}
    q_train = generate_puppet_dataset(observe_bar=ab.observe_bar, progress=False).q_rec.reshape(-1, puppet.n)
    k, sweep = choose_gain_scale(puppet, model, q_train, settings, grid, targets=targets)
    res = run_puppet_regulation(puppet, model, targets, latent_gains(model, q_train, k), settings,
                                controllers=("rolnn",), progress=False)
    finals = [e["controllers"]["rolnn"] for e in regulation_summary(res)]
    out["regulation"] = {"kd_full": k, "at_grid_edge": at_grid_edge(k, sweep),
                         "sweep": {str(kk): v for kk, v in sweep.items()},
                         "initial_mm": [c["initial_mm"] for c in finals], "final_mm": [c["final_mm"] for c in finals],
                         "final_abs_u": [c["final_abs_u"] for c in finals]}
    out["predictive"] = bool(out["actuation"].get("median_cos", float("-inf")) > PREDICTIVE_COS)
    return out


def run_task(ab: Ablation, root: str | Path, max_seconds: float | None = None,
             settings: PuppetRegulationSettings = PUPPET_REGULATION, grid: tuple[float, ...] = PUPPET_KD_FULL_GRID
             ) -> dict:
    """Train an ablation to its budget (resumable; the baseline reads the committed run's snapshot at the budget
    instead), score it, and write ``root/<name>/result.json``. Returns the result, or ``{"stopped": epoch}`` when
    ``max_seconds`` ran out first (rerun to continue). ``settings``, ``grid``: those of :func:`score`."""
    t0 = time.perf_counter()
    done = Path(root) / ab.name / "result.json"
    if done.is_file():  # scored before with the same task and grid: nothing to do
        old = json.loads(done.read_text())
        if old.get("key") == ab.key() and old.get("grid") == list(grid):
            return old
    if ab == ABLATIONS["baseline"]:  # the committed run, which trained with exactly these settings
        model = load_pretrained("puppet", f"epoch_{ab.n_epochs:04d}")
        log_seconds = None
    else:
        _, log = train_task(ab, root, max_seconds=max_seconds)
        if log[-1]["epoch"] < ab.n_epochs:
            return {"stopped": int(log[-1]["epoch"]), "of": ab.n_epochs}
        model = ROLNN.load(Path(root) / ab.name / "final.pt", manifest=Path(root) / "MANIFEST.json")  # float64
        log_seconds = sum(e["seconds"] for e in log)
    result = {"ablation": dataclasses.asdict(ab), "key": ab.key(), "epochs": ab.n_epochs,
              "training_seconds": log_seconds, **score(model, ab, settings, grid)}
    result["scoring_seconds"] = time.perf_counter() - t0
    out = Path(root) / ab.name
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    return result


def gather(root: str | Path) -> dict[str, dict]:
    """Every finished ablation's result under ``root``, by name."""
    out = {}
    for path in sorted(Path(root).glob("*/result.json")):
        out[path.parent.name] = json.loads(path.read_text())
    return out


def table(results: dict[str, dict]) -> str:
    """Markdown: per ablation the median step-response cosine, the prediction error after the longest horizon
    against the motion, and the validation regulation."""
    rows = []
    horizon = None
    for name, r in results.items():
        a, p, g = r["actuation"], r["prediction"], r["regulation"]
        fin = ", ".join("diverged" if f is None else f"{f:.1f}" for f in g["final_mm"])
        initial = ", ".join(f"{i:.0f}" for i in g["initial_mm"])
        cos = ("diverged" if "diverged" in a else
               f"{a['median_cos']:.2f} ({100 * a['fraction_cos_above_0.5']:.0f} % > 0.5)")
        if "diverged" in p:
            pred = "diverged"
        else:
            horizon = p["horizons_s"][-1]
            pred = (", ".join(f"{e[-1]:.0f}" for e in p["error_mm"]) + " vs "
                    + ", ".join(f"{m[-1]:.0f}" for m in p["motion_mm"]))
        edge = " (grid edge)" if g.get("at_grid_edge") else ""
        rows.append(f"| {name} | {r['epochs']} | {cos} | {pred} | k = {g['kd_full']}{edge}: {initial} -> {fin} |")
    after = f"after {horizon:g} s " if horizon is not None else ""
    return (f"| ablation | epochs | step-response median cosine | prediction error vs motion {after}[mm] | "
            "validation regulation [mm] |\n|---|---|---|---|---|\n" + "\n".join(rows))


def main(argv: list[str] | None = None) -> int:
    import argparse

    from rolnn.systems.pendulum.sweep import run_sweep  # the Dask runner of the sweep, reused

    ap = argparse.ArgumentParser(prog="python -m rolnn.systems.puppet.ablations",
                                 description="the puppet ablations: train (resumable) and score through Dask")
    ap.add_argument("names", nargs="*", default=list(ABLATIONS), help=f"default: {' '.join(ABLATIONS)}")
    ap.add_argument("--root", type=Path, default=None, help="default: data/ablations/puppet")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--max-minutes", type=float, default=None, help="stop each training cleanly after this long")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in ABLATIONS]
    if unknown:
        ap.error(f"unknown ablations {unknown}; choose from {', '.join(ABLATIONS)}")
    root = args.root or default_root()
    max_seconds = None if args.max_minutes is None else 60 * args.max_minutes

    def fn(ab: Ablation, r: str) -> dict:
        return run_task(ab, r, max_seconds)

    fn.__name__ = "ablation"
    out = run_sweep([ABLATIONS[n] for n in args.names], root, n_workers=args.workers, fn=fn)
    for name, r in out["results"].items():
        print(name, f"stopped at epoch {r['stopped']} of {r['of']}" if "stopped" in r else
              f"median cosine {r['actuation']['median_cos']:.2f}")
    for name, err in out["failures"].items():
        print(name, "FAILED:", err)
    return 0 if not out["failures"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
