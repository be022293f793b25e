"""The pendulum chapters' text and tables (Markdown) of the experiments' numbers: gains, diverged runs, the
set-point split, the reference sampling, the coverage of the circles and the stress-test claims.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rolnn.core.checkpoints import best_snapshot
from rolnn.evaluation import fmt_value, verdict
from rolnn.paths import check_provenance, read_results
from rolnn.plotting import controller_label
from rolnn.systems.pendulum.config import PENDULUM_RUNS

if TYPE_CHECKING:
    from rolnn.systems.pendulum.gains import Gains

def stress_test_claims(chapter: str) -> str:
    """A markdown table of a chapter's claims measured on the ``coupled`` stress-test variant, from its committed
    paper-scale results (``results/coupled/<chapter>.json``, written by ``make coupled``). Refused where the
    committed coupled model is not the one they were computed from: by the sha256 of every model the run loaded
    (``rolnn.paths.check_provenance``) where the file records them, else by the best snapshot and its epoch."""
    r = read_results(chapter, variant="coupled")
    if r.get("variant") != "coupled" or r.get("quick"):
        raise ValueError(f"results/coupled/{chapter}.json is not a paper-scale run of the coupled variant: "
                         "rerun `make coupled`")
    if "provenance" in r and (problems := check_provenance(r, f"results/coupled/{chapter}.json")):
        raise ValueError("; ".join(problems) + " (`make coupled`)")
    snap, epoch = best_snapshot(PENDULUM_RUNS["coupled"])
    if (r.get("model"), r.get("model_epoch")) != (snap, epoch):
        raise ValueError(f"results/coupled/{chapter}.json quotes the coupled model {r.get('model')}.pt (epoch "
                         f"{r.get('model_epoch')}), but the committed one is {snap}.pt (epoch {epoch}): rerun "
                         "`make coupled` before the book quotes it")
    rows = "\n".join(f"| {c['claim']} | {verdict(c['reproduced'])} | {c['numbers']} |" for c in r["claims"])
    return (f"Coupled variant, model `{r['model']}.pt` (epoch {r['model_epoch']}), {r['n_trials']} trials "
            f"(`results/coupled/{chapter}.json`):\n\n| claim | status | numbers |\n|---|---|---|\n{rows}")


# ----------------------------------------------------------------------------- the chapters' analyses (03, 04)
def setpoint_split_table(split: dict, fmt: object) -> str:
    """Markdown: :func:`setpoint_split`; ``fmt(name, x)`` formats a controller's median (value_formatter)."""
    names = list(split["median_final"]["inside"])
    head = "| set points | count | " + " | ".join(controller_label(n) for n in names) + " |\n"
    head += "|---|---|" + "---|" * len(names) + "\n"
    rows = []
    for group in ("inside", "outside"):
        med = split["median_final"][group]
        rows.append(f"| {group} the training range | {split[f'n_{group}']} | "
                    + " | ".join("none" if med[n] is None else fmt(n, med[n]) for n in names) + " |")
    return head + "\n".join(rows)


def value_formatter(diverged: dict[str, list[int]], n_trials: int):  # noqa: ANN201 - returns fmt(name, x, unit="")
    """``fmt(name, x, unit="")``: a controller's median for a reader, "diverged (k of n)" instead of inf."""

    def fmt(name: str, x: float, unit: str = "") -> str:
        return fmt_value(x, len(diverged.get(name, ())), n_trials, unit)

    return fmt


def gains_table(paper: tuple[tuple[float, ...], tuple[float, ...]], designed: Gains, digits: int = 2) -> str:
    """Markdown: the paper's and the designed latent Kp, Kd."""
    kp, kd = designed.latent_kp, designed.latent_kd
    return ("| gains | latent Kp | latent Kd |\n|---|---|---|\n"
            f"| paper | {paper[0]} | {paper[1]} |\n"
            f"| designed (App. gains) | {tuple(round(x, digits) for x in kp)} | "
            f"{tuple(round(x, digits) for x in kd)} |")


def coverage_table(coverage: list[dict]) -> str:
    """Markdown: :func:`tracking_coverage` per circle."""
    def ok(c: dict, name: str) -> str:
        return "diverged" if c["diverged"][name] else "ok"

    rows = "\n".join(
        f"| {i + 1} | {c['frequency']:.2f} | {c['radius']:.2f} | {100 * c['fraction_outside']:.0f} % | "
        f"{c['max_speed_over_train']:.1f} | {100 * c['feedforward_error']['median_relative']:.0f} % | "
        f"{100 * c['feedforward_error']['nominal_median_relative']:.0f} % | "
        f"{100 * c['feedforward_error']['floor_median_relative']:.0f} % | {ok(c, 'rolnn')} | "
        f"{ok(c, 'rolnn_designed')} | {ok(c, 'hybrid')} |" for i, c in enumerate(coverage))
    return ("| circle | f [Hz] | r [m] | outside the training box | max latent speed / training p99.5 | feedforward "
            "error | nominal | floor | RO-LNN (paper gains) | RO-LNN (designed) | hybrid |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n" + rows)


def sampling_text(sampling: dict, max_latent_outside: float) -> str:
    """One sentence: how many circles were drawn and why some were drawn again."""
    return (f"Circles drawn: {sampling['accepted'] + sampling['rejected']}; drawn again: "
            f"{sampling['rejected_joint_range']} whose joint reference left the training data's range, "
            f"{sampling['rejected_latent_box']} with more than {100 * max_latent_outside:.0f} % of their states "
            f"outside the model's latent box (rejection rate {100 * sampling['rejection_rate']:.0f} %).")


def diverged_text(diverged: dict[str, list[int]], n_trials: int, item: str = "run") -> str:
    """One sentence: the diverged runs of each controller (0-based indices in ``diverged``), numbered from 1 as the
    chapters' tables number their set points and circles (``item``: "set point", "circle")."""
    from rolnn.plotting import controller_label

    def one(name: str, v: list[int]) -> str:
        where = f" ({item}s {', '.join(str(i + 1) for i in v)})" if len(v) > 1 else f" ({item} {v[0] + 1})" if v else ""
        return f"{controller_label(name)} {len(v)}{where}"

    return f"Diverged runs (of {n_trials}): " + ", ".join(one(k, v) for k, v in diverged.items()) + "."


