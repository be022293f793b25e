"""Write book/execution.md, the book's execution-status page: per notebook its runtime, scale, pass/fail, and where
and when it ran (date, git commit, Python and package versions, the machine), from the record that
tools/run_notebooks.py keeps in book/executed/status.json (never hand-typed)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def status_page(status: dict, run: dict | None = None) -> str:
    """The page's Markdown for a status record (notebook stem -> run) and the last run as a whole (``run.json``:
    its wall time and the notebooks executed side by side)."""
    head = ("# Execution status\n\nEvery chapter of this book is a notebook executed by papermill "
            "(`tools/run_notebooks.py`); this page is written from that run's record, not by hand.\n\n")
    if not status:
        return head + "No notebook was executed for this build (book/executed/status.json is missing).\n"
    rows = "\n".join(
        f"| [{name}](executed/{name}) | {r['scale']} | {'passed' if r['passed'] else 'FAILED: ' + r['error']} | "
        f"{r['seconds']:.0f} | {r['date']} | `{r['commit']}`{' (with local changes)' if r['dirty'] else ''} |"
        for name, r in sorted(status.items()))
    total = sum(r["seconds"] for r in status.values())
    envs = {json.dumps({k: r[k] for k in ("python", "versions", "cores", "cpu", "platform")}, sort_keys=True)
            for r in status.values()}
    env_rows = []
    for e in sorted(envs):
        d = json.loads(e)
        versions = ", ".join(f"{k} {v}" for k, v in d["versions"].items())
        env_rows.append(f"- Python {d['python']}; {versions}; {d['cores']} cores ({d['cpu']}); {d['platform']}")
    return (head + "| notebook | scale | status | seconds | date | commit |\n|---|---|---|---|---|---|\n" + rows
            + f"\n\nTotal: {total:.0f} s of notebook execution" + _wall(run) + ".\n\n**Environment**"
            + (" (the notebooks ran in more than one)" if len(envs) > 1 else "") + ":\n\n" + "\n".join(env_rows)
            + "\n")


def _wall(run: dict | None) -> str:
    if not run or run.get("workers", 1) <= 1:
        return ""
    warm = run.get("warm_up_seconds") or {}
    built = (f", after building once what the chapters share ({', '.join(f'{k} {v:.0f} s' for k, v in warm.items())}"
             "; a part already built takes a second)") if warm else ""
    return (f"; the last run executed {len(run['notebooks'])} notebooks on {run['workers']} workers side by side "
            f"(Dask, one thread each) in {run['wall_seconds']:.0f} s{built}")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    executed = Path(args[0]) if args else ROOT / "book" / "executed"
    path = executed / "status.json"
    status = json.loads(path.read_text()) if path.is_file() else {}
    run = json.loads((executed / "run.json").read_text()) if (executed / "run.json").is_file() else None
    (ROOT / "book" / "execution.md").write_text(status_page(status, run))
    return 0


if __name__ == "__main__":
    sys.exit(main())
