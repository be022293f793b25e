"""Command line: ``python -m rolnn train --system <name>`` (a paper-scale RO-LNN training, resumable) and
``python -m rolnn sweep ...`` (the orthogonality sweep of DESIGN section 9, through Dask; ``--help`` lists its
commands)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from rolnn import systems
from rolnn.paths import file_in_the_way


def train_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m rolnn train",
                                 description="Train an RO-LNN at paper scale (resumes by default).")
    ap.add_argument("--system", choices=systems.names(), default="pendulum")
    ap.add_argument("--variant", default="paper", help="the system's variant (pendulum: paper or coupled)")
    ap.add_argument("--max-minutes", type=float, default=None, help="stop cleanly after this long")
    ap.add_argument("--epochs", type=int, default=None, help="default: the committed run's")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    ap.add_argument("--recipe", default=None,
                    help="pendulum: a change of the recipe study (rolnn.systems.pendulum.recipes_study.STUDY), trained "
                         "on from the study's task into data/checkpoints/pendulum_<recipe>_s<seed>")
    ap.add_argument("--seed", type=int, default=None, help="with --recipe: the seed (windows and initialisation)")
    ap.add_argument("--adopt-unrecorded", action="store_true",
                    help="resume, once, a checkpoint written before resume records existed (no data hash)")
    return ap


def train(argv: list[str]) -> int:
    ap = train_parser()
    args = ap.parse_args(argv)
    if args.epochs is not None and args.epochs < 1:
        ap.error(f"--epochs must be a positive number of epochs, got {args.epochs}")
    if args.max_minutes is not None and not (math.isfinite(args.max_minutes) and args.max_minutes > 0):
        ap.error(f"--max-minutes must be a positive finite number, got {args.max_minutes}")
    if args.out is not None:  # before any data is loaded or simulated
        bad = file_in_the_way(args.out)
        if bad is not None:
            ap.error(f"--out {args.out}: {bad} is a file, not a folder; name a folder for the run")
    try:
        epochs, log = systems.train_entry(args.system)(args)
    except ValueError as exc:  # a bad variant or a checkpoint that cannot be resumed: say what to do
        ap.error(str(exc))
    print(f"stopped at epoch {log[-1]['epoch']} of {epochs}: loss {log[-1]['total']:.4g}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"train": train, "sweep": _sweep}
    if not argv or argv[0] not in commands:
        print(f"usage: python -m rolnn {{{','.join(commands)}}} ... (--help after a command for its options)",
              file=sys.stderr)
        return 2
    return commands[argv[0]](argv[1:])


def _sweep(argv: list[str]) -> int:
    from rolnn.systems.pendulum.sweep import main as sweep_main

    return sweep_main(argv)


if __name__ == "__main__":
    raise SystemExit(main())
