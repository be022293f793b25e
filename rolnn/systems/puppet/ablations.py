"""Why does the learned actuation not predict the wrist? Short trainings that change one property of the puppet's
set-up each, scored with the checks of the learned input (issue: the puppet ablations).

- ``baseline``: today's paper-faithful set-up (the committed run at the same budget: its snapshot there);
- ``bar_observed`` (H1, what the model cannot see): the 3 bar points appended to q (360 coordinates), a deviation
  from the paper, which observes the puppet only (the robot knows its own wrist pose);
- ``horizon_100``, ``horizon_250`` (H2, too little signal per window): windows of 100 and 250 steps of 1 ms
  instead of 10, over 1/10 and 1/25 of the epochs (equal compute);
- ``native_100hz`` (the recording rate): the simulation recorded at 100 Hz instead of the camera's 4 Hz, both
  interpolated to the 1 ms training grid.
- ``exciting`` (is the input map unidentifiable from the paper's data?, ours): the paper's 18 smooth profiles plus 9
  random-step and 9 multisine wrist commands along random directions within the paper's speed range
  (:mod:`rolnn.systems.puppet.commands`), recorded the same way.
- ``effect``, ``effect_low`` (is the input map unlearnable from eq. loss_RO_LNN?, ours): the paper's data plus a
  term on the input's effect (:mod:`rolnn.core.effect`: the decoded difference of two latent rollouts from one state,
  under the recorded command and under u = 0, against the simulation's; pairs from
  :mod:`rolnn.systems.puppet.effects`), weights :data:`EFFECT_WEIGHTS`; ``effect_exciting`` with the exciting
  commands too.
- ``bar_input`` (the wrist as a velocity input, ours, a departure from the paper's model): the model's inputs are
  the bar's angles, the integral of the commands, and the strings' pull d phi^T B_theta q_bar
  (:mod:`rolnn.systems.puppet.bar`); its controller drives the bar to the angles the latent PD+ asks for.

Each task trains resumably into ``data/ablations/puppet/<name>/`` (through Dask, as the sweep does) and is scored
by :func:`score`: the step-response cosines (:func:`~rolnn.systems.puppet.checks.actuation_check`) from the
initial pose and the validation references' rest states, the open-loop prediction of the validation pulses
(:func:`~rolnn.systems.puppet.checks.prediction_check`) and the validation regulation at the gain scale
chosen on them. The test references are never used here.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rolnn.core.model import ROLNN, ModelConfig, load_pretrained
from rolnn.core.training import TrainSettings, train
from rolnn.evaluation.claims import PREDICTIVE_COS, Claim
from rolnn.paths import project_root
from rolnn.runner import run_each
from rolnn.systems.puppet.bar import reference_bar_angles, uses_bar_input
from rolnn.systems.puppet.checks import (
    actuation_agreement,
    actuation_check,
    actuation_summary,
    prediction_check,
    prediction_record,
    step_response_runs,
)
from rolnn.systems.puppet.config import (
    PUPPET_KD_FULL_GRID,
    PUPPET_PREDICTION_HORIZONS,
    PUPPET_REGULATION,
    PuppetRegulationSettings,
)
from rolnn.systems.puppet.data import generate_puppet_dataset
from rolnn.systems.puppet.effects import EffectSettings, effect_pairs
from rolnn.systems.puppet.experiments import (
    at_grid_edge,
    choose_gain_scale,
    latent_gains,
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
    exciting: int = 0
    effect_weight: float = 0.0
    bar_input: bool = False

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"an ablation's name must be a plain identifier, got {self.name!r}")
        if not (self.record_hz > 0 and self.horizon >= 1 and self.n_windows >= 1):
            raise ValueError(f"ablation {self.name}: record_hz, horizon and n_windows must be positive")
        if not self.effect_weight >= 0:
            raise ValueError(f"ablation {self.name}: effect_weight must be >= 0, got {self.effect_weight}")

    @property
    def n_epochs(self) -> int:
        return self.epochs if self.epochs is not None else max(1, BUDGET // self.horizon)

    def settings(self) -> TrainSettings:
        """The committed run's settings (PUPPET_SETTINGS) with this horizon, budget, seed and windows; snapshots
        at 0, 1/10, 1/2 and the end."""
        e = self.n_epochs
        return dataclasses.replace(PUPPET_SETTINGS, horizon=self.horizon, epochs=e, seed=self.seed,
                                   n_windows=self.n_windows, snapshots=tuple(sorted({0, max(1, e // 10), e // 2, e})),
                                   effect_weight=self.effect_weight)

    def model_config(self) -> ModelConfig:
        n = Puppet(observe_bar=self.observe_bar).n
        return dataclasses.replace(PUPPET_MODEL, dims=(n, *PUPPET_MODEL.dims[1:]), seed=self.seed,
                                   bar_input=self.bar_input)

    def key(self) -> str:
        """sha256 (16 hex digits) of everything that defines the task (a field added later counts only where it
        differs from its default, so that the tasks scored before keep their keys)."""
        d = dataclasses.asdict(self)
        for name, default in LATER_FIELDS.items():
            if d[name] == default:
                d.pop(name)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


LATER_FIELDS = {"exciting": 0, "effect_weight": 0.0, "bar_input": False}
"""The fields added after the first ablations were scored, and their defaults (where a field is at its default,
:meth:`Ablation.key` leaves it out)."""

EFFECT_WEIGHTS = (0.1, 1.0)
"""The validation grid of the input-effect weight (ours, :mod:`rolnn.core.effect`): the term is 1 for a model
that predicts no effect, against eq. loss_RO_LNN's ~0.3 at the budget; ``effect`` and ``effect_low`` train with
each, and the weight of the larger validation cosine is the one ``effect_exciting`` trains with (it holds 1.0 until
then: the rule, fixed before either is scored; the command line refuses to train it before the rule is applied,
:func:`effect_exciting_rule`)."""


def effect_exciting_rule(results: dict[str, dict]) -> str | None:
    """Why ``effect_exciting`` may not train yet under the rule of :data:`EFFECT_WEIGHTS` (None: it may): both
    ``effect`` and ``effect_low`` scored, and its registered weight that of the larger validation cosine of the
    two (a diverged check counts as -inf; ties: the registered 1.0)."""
    missing = [n for n in ("effect", "effect_low") if n not in results]
    if missing:
        return (f"effect_exciting trains with the input-effect weight of the better validation cosine of effect and "
                f"effect_low; score {' and '.join(missing)} first (python -m rolnn.systems.puppet.ablations "
                f"{' '.join(missing)})")
    cos = {n: float(results[n]["actuation"].get("median_cos", float("-inf"))) for n in ("effect", "effect_low")}
    best = "effect_low" if cos["effect_low"] > cos["effect"] else "effect"
    want, have = ABLATIONS[best].effect_weight, ABLATIONS["effect_exciting"].effect_weight
    if want != have:
        return (f"the rule picks w = {want:g} ({best}'s validation cosine {cos[best]:.2f} against "
                f"{min(cos.values()):.2f}), but effect_exciting is registered with w = {have:g}: change its "
                "weight in rolnn.systems.puppet.ablations.ABLATIONS first (its key changes with it)")
    return None


ABLATIONS: dict[str, Ablation] = {a.name: a for a in (
    Ablation("baseline"),
    Ablation("bar_observed", observe_bar=True),
    Ablation("horizon_100", horizon=100),
    Ablation("horizon_250", horizon=250),
    Ablation("native_100hz", record_hz=100.0),
    Ablation("exciting", exciting=9),
    Ablation("effect", effect_weight=EFFECT_WEIGHTS[1]),
    Ablation("effect_low", effect_weight=EFFECT_WEIGHTS[0]),
    Ablation("effect_exciting", exciting=9, effect_weight=EFFECT_WEIGHTS[1]),
    Ablation("bar_input", bar_input=True),
)}
"""The ablations of the issue; ``baseline`` is the committed run's training (its snapshot at the budget)."""


def default_root() -> Path:
    return project_root() / "data" / "ablations" / "puppet"


def data_for(ab: Ablation, progress: bool = False) -> object:
    """The command runs of an ablation (the default 18 runs of 10 s, at its rate, with or without the bar, and its
    exciting runs: ``exciting`` random-step and ``exciting`` multisine commands, :mod:`rolnn.systems.puppet.commands`).
    """
    return generate_puppet_dataset(record_hz=ab.record_hz, observe_bar=ab.observe_bar, progress=progress,
                                   exciting=ab.exciting)


def train_task(ab: Ablation, root: str | Path, max_seconds: float | None = None, progress: bool = False,
               adopt_unrecorded: bool = False) -> tuple[ROLNN, list[dict]]:
    """Train (or resume) an ablation into ``root/<name>/`` (manifest ``root/MANIFEST.json``); ``adopt_unrecorded``:
    that of :func:`~rolnn.core.training.train`."""
    return _train(ab, ab.settings(), Path(root) / ab.name, Path(root) / "MANIFEST.json", max_seconds=max_seconds,
                  progress=progress, adopt_unrecorded=adopt_unrecorded)


def _train(ab: Ablation, s: TrainSettings, out: Path, manifest: Path, **kw: object) -> tuple[ROLNN, list[dict]]:
    """Train (or resume) ``ab``'s model on its windows with settings ``s`` into ``out``; ``kw["system"]`` entries
    add to the run's record."""
    windows = make_puppet_windows(data_for(ab), s.n_windows, s.horizon, s.dt, s.seed, bar_input=ab.bar_input)
    if ab.effect_weight > 0:
        windows.effect = effect_pairs(EffectSettings(seed=s.seed), exciting=ab.exciting, observe_bar=ab.observe_bar)
    system = {"name": "puppet", "ablation": dataclasses.asdict(ab), **kw.pop("system", {})}
    return train(windows, out, s, ab.model_config(), manifest=manifest, system=system, **kw)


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
        if uses_bar_input(model):  # the bar's angles at each start: 0 at the settled pose, the pulse's integral
            theta0 = np.stack([np.zeros(3)] + [reference_bar_angles(x, settings) for x in targets])
            check = actuation_agreement(model, step_response_runs(puppet, starts), theta0=theta0)
        else:
            check = actuation_check(puppet, model, starts)
        out["actuation"] = actuation_summary(check)
    except FloatingPointError as exc:
        out["actuation"] = {"diverged": str(exc)}
    try:
        seconds = min(settings.settle, max(PUPPET_PREDICTION_HORIZONS))
        pred = prediction_check(puppet, model, [x.command for x in targets], seconds)
        out["prediction"] = prediction_record(pred)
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
             settings: PuppetRegulationSettings = PUPPET_REGULATION, grid: tuple[float, ...] = PUPPET_KD_FULL_GRID,
             adopt_unrecorded: bool = False) -> dict:
    """Train an ablation to its budget (resumable; the baseline reads the committed run's snapshot at the budget
    instead), score it, and write ``root/<name>/result.json``. Returns the result, or ``{"stopped": epoch}`` when
    ``max_seconds`` ran out first (rerun to continue). ``settings``, ``grid``: those of :func:`score`."""
    t0 = time.perf_counter()
    done = Path(root) / ab.name / "result.json"
    if done.is_file():  # scored before with the same task and grid: nothing to do
        old = json.loads(done.read_text())
        if old.get("key") == ab.key() and old.get("grid") == list(grid):
            return old
    diverged = training_divergence(ab, root)
    if diverged is not None:  # a resume would repeat it (the run is deterministic): recorded, not retried
        return {"training_diverged": diverged}
    if ab == ABLATIONS["baseline"]:  # the committed run, which trained with exactly these settings
        model = load_pretrained("puppet", f"epoch_{ab.n_epochs:04d}")
        log_seconds = None
    else:
        try:
            _, log = train_task(ab, root, max_seconds=max_seconds, adopt_unrecorded=adopt_unrecorded)
        except FloatingPointError:
            diverged = training_divergence(ab, root)
            if diverged is None:
                raise
            return {"training_diverged": diverged}
        if log[-1]["epoch"] < ab.n_epochs:
            return {"stopped": int(log[-1]["epoch"]), "of": ab.n_epochs}
        model = ROLNN.load(Path(root) / ab.name / "final.pt", manifest=Path(root) / "MANIFEST.json")  # float64
        log_seconds = sum(e["seconds"] for e in log)
    t_score = time.perf_counter()
    result = {"ablation": dataclasses.asdict(ab), "key": ab.key(), "epochs": ab.n_epochs,
              "training_seconds": log_seconds, **score(model, ab, settings, grid)}
    result["scoring_seconds"] = time.perf_counter() - t_score  # the scoring alone (before: from the call's start)
    result["call_seconds"] = time.perf_counter() - t0
    out = Path(root) / ab.name
    out.mkdir(parents=True, exist_ok=True)
    (out / "result.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    return result


def training_divergence(ab: Ablation, root: str | Path) -> dict | None:
    """The record of ``ab``'s training under ``root`` where its loss turned non-finite (``diverged.json`` of
    :func:`rolnn.core.training.train`: the epoch, the last good checkpoint, the losses and the message), if the
    run folder's log is of this very task (its settings); else None. Such a set-up cannot be scored: its
    checks report it as diverged in training, and the adoption does not see it."""
    folder = Path(root) / ab.name
    rec, log = folder / "diverged.json", folder / "log.json"
    if not rec.is_file() or (folder / "result.json").is_file() or not log.is_file():
        return None
    logged = json.loads(log.read_text())["meta"].get("system", {}).get("ablation")
    fields = {f.name for f in dataclasses.fields(Ablation)}
    if not isinstance(logged, dict) or not set(logged) <= fields or Ablation(**logged).key() != ab.key():
        return None  # another task's folder (a field added later, at its default, keeps the key)
    return divergence_record(folder)


def divergence_record(folder: str | Path) -> dict | None:
    """The epoch, the last good checkpoint and the losses of ``folder/diverged.json`` (written by
    :func:`rolnn.core.training.train` where a run's loss turned non-finite); None where there is none."""
    rec = Path(folder) / "diverged.json"
    if not rec.is_file():
        return None
    out = json.loads(rec.read_text())
    return {"epoch": int(out["epoch"]), "last_checkpoint": out["last_checkpoint"], "losses": out["losses"]}


def training_failures(root: str | Path) -> dict[str, dict]:
    """Per run under ``root`` whose training diverged (:func:`training_divergence`; registered ablations and their
    seed variants ``<name>_seed<N>``), its record, by name."""
    out = {}
    for rec in sorted(Path(root).glob("*/diverged.json")):
        name = rec.parent.name
        base, _, seed = name.rpartition("_seed")
        ab = (ABLATIONS.get(name) if name in ABLATIONS else
              seed_variants([ABLATIONS[base]], int(seed))[0] if base in ABLATIONS and seed.isdigit() else None)
        d = None if ab is None else training_divergence(ab, root)
        if d is not None:
            out[name] = d
    return out


def seed_variants(tasks: list[Ablation], seed: int) -> list[Ablation]:
    """The ablations ``tasks`` with another seed (data windows and initial weights), named ``<name>_seed<N>``."""
    return [dataclasses.replace(a, name=f"{a.name}_seed{seed}", seed=seed) for a in tasks]


def seed_root(root: str | Path) -> Path:
    """Where the seed runs of ``root``'s ablations live (``root/seeds``): :func:`gather` of ``root``, and so the
    adoption, does not see them."""
    return Path(root) / "seeds"


def gather(root: str | Path) -> dict[str, dict]:
    """Every finished ablation's result under ``root``, by name."""
    out = {}
    for path in sorted(Path(root).glob("*/result.json")):
        out[path.parent.name] = json.loads(path.read_text())
    return out


def final_ratios(regulation: dict) -> list[float]:
    """Final / initial distance per validation reference of a result's ``regulation`` (inf where a run diverged)."""
    return [float("inf") if f is None else f / i
            for f, i in zip(regulation["final_mm"], regulation["initial_mm"], strict=True)]


def validation_ratio(result: dict) -> float:
    """The median over the validation references of final / initial distance under the RO-LNN lift (inf where a
    run diverged): the score an ablation is adopted by (:func:`adopt`)."""
    ratios = final_ratios(result["regulation"])
    return float(sorted(ratios)[len(ratios) // 2]) if ratios else float("inf")


def adopt(results: dict[str, dict]) -> str:
    """The ablation to adopt, decided on validation data only (fixed before the results were seen): the lowest
    :func:`validation_ratio` (the chapter's objective, regulation), ties broken by the higher median
    step-response cosine. Raises if no result is given."""
    if not results:
        raise ValueError("no scored ablation to adopt: run python -m rolnn.systems.puppet.ablations first")

    def cos(r: dict) -> float:
        return float(r["actuation"].get("median_cos", float("-inf")))

    return min(results, key=lambda n: (validation_ratio(results[n]), -cos(results[n])))


def record(results: dict[str, dict]) -> dict:
    """What ``results/puppet_ablations.json`` holds: per ablation its settings, epochs, training time, the checks'
    summaries, the validation regulation and ratio, and whether the input is predictive; the adopted one."""
    rows = {}
    for name, r in results.items():
        rows[name] = {"ablation": r["ablation"], "epochs": r["epochs"], "training_seconds": r["training_seconds"],
                      "grid": r["grid"],
                      "actuation": r["actuation"], "prediction": r["prediction"], "regulation": r["regulation"],
                      "validation_ratio": validation_ratio(r), "predictive": r["predictive"]}
    return {"budget_epochs_x_horizon": BUDGET, "predictive_cos": PREDICTIVE_COS, "ablations": rows,
            "adopted": adopt(results) if results else None}


def predictive_diagnosis(results: dict[str, dict], source: str = "executed/06_puppet") -> Claim:
    """Issue item: does any ablation make the learned input predictive (median step-response cosine above
    :data:`~rolnn.evaluation.claims.PREDICTIVE_COS`)? The numbers of each."""
    def cos(r: dict) -> str:
        return "diverged" if "diverged" in r["actuation"] else f"{r['actuation']['median_cos']:.2f}"

    ok = any(r["predictive"] for r in results.values()) if results else None
    return Claim(f"diagnosis (ours): an ablation of the set-up makes the learned input predictive (median "
                 f"step-response cosine > {PREDICTIVE_COS}; budget runs at equal compute, steps from the initial "
                 f"pose and the validation references' rest states)", ok,
                 "; ".join(f"{n} {cos(r)}" for n, r in results.items()) or "no ablation scored", source,
                 None if ok is None else ("met" if ok else "not met"))


def main(argv: list[str] | None = None) -> int:
    from rolnn.systems.puppet.adopted import CONVERGED_EPOCHS, continue_adopted  # it imports this module

    ap = argparse.ArgumentParser(prog="python -m rolnn.systems.puppet.ablations",
                                 description="the puppet ablations: train (resumable) and score through Dask")
    ap.add_argument("names", nargs="*", default=list(ABLATIONS), help=f"default: {' '.join(ABLATIONS)}")
    ap.add_argument("--root", type=Path, default=None, help="default: data/ablations/puppet")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--max-minutes", type=float, default=None, help="stop each training cleanly after this long")
    ap.add_argument("--adopt-unrecorded", action="store_true",
                    help="resume, once, checkpoints written before the windows fingerprint existed")
    ap.add_argument("--seed", type=int, default=None,
                    help="train and score the ablations with this seed instead (the seed check of an adoption): "
                         "into <root>/seeds/<name>_seed<N>/, which the adoption does not read")
    ap.add_argument("--continue-to", type=int, default=None, metavar="EPOCHS",
                    help=f"train one adopted ablation on to EPOCHS (e.g. {CONVERGED_EPOCHS}) into "
                         "data/checkpoints/puppet_<name>/ (resumable), instead of the budget runs")
    ap.add_argument("--out-root", type=Path, default=None,
                    help="with --continue-to: where the long run goes (default data/checkpoints; e.g. the main "
                         "checkout's, when training from a worktree)")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in ABLATIONS]
    if unknown:
        ap.error(f"unknown ablations {unknown}; choose from {', '.join(ABLATIONS)}")
    root = args.root or default_root()
    max_seconds = None if args.max_minutes is None else 60 * args.max_minutes
    if args.continue_to is not None:
        if len(args.names) != 1 or args.names[0] == "baseline":
            ap.error("--continue-to trains one ablation (not the baseline, whose long run is data/checkpoints/puppet)")
        try:
            _, log = continue_adopted(ABLATIONS[args.names[0]], args.continue_to, root, out_root=args.out_root,
                                      max_seconds=max_seconds, progress=True)
        except FloatingPointError as e:  # diverged now or before: recorded in the run's diverged.json
            print(f"training diverged: {e}", file=sys.stderr)
            return 1
        print(args.names[0], f"epoch {log[-1]['epoch']} of {args.continue_to}, loss {log[-1]['total']:.4g}")
        return 0

    def fn(ab: Ablation, r: str) -> dict:
        return run_task(ab, r, max_seconds, adopt_unrecorded=args.adopt_unrecorded)

    fn.__name__ = "ablation"
    names = list(args.names)
    why = effect_exciting_rule(gather(root)) if "effect_exciting" in names else None
    if why and names != list(ABLATIONS):  # named: refuse
        ap.error(why)
    if why:  # the default list: the others go on
        print("skipped:", why)
        names.remove("effect_exciting")
    tasks = [ABLATIONS[n] for n in names]
    if args.seed is not None:
        if args.seed < 0 or "baseline" in args.names:
            ap.error("--seed needs a seed >= 0 and ablations other than the baseline (the committed run)")
        tasks = seed_variants(tasks, args.seed)
        root = seed_root(root)
    out = run_each(tasks, fn, str(root), n_workers=args.workers)
    for name, r in out["results"].items():
        if "training_diverged" in r:
            d = r["training_diverged"]
            print(name, f"diverged in training at epoch {d['epoch']} ({d['losses']}); not scored, not retried "
                  f"(a resume from epoch {d['last_checkpoint']} repeats it)")
            continue
        print(name, f"stopped at epoch {r['stopped']} of {r['of']}" if "stopped" in r else
              f"median cosine {r['actuation']['median_cos']:.2f}")
    for name, err in out["failures"].items():
        print(name, "FAILED:", err)
    return 0 if not out["failures"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
