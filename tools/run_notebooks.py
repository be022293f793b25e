"""Execute every notebook with papermill into book/executed/ (quick by default, --full for paper scale).

The executed copies are what the book renders; the injected-parameters cell is tagged
``remove-cell`` so that the book hides it. Any failing cell fails the run (non-zero exit).
"""

from __future__ import annotations

import argparse
import ast
import datetime
import json
import os
import platform
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import nbformat
import papermill as pm
import torch

from rolnn import warmup
from rolnn.chapters import all_chapters
from rolnn.paths import ensure_folder

ROOT = Path(__file__).resolve().parents[1]


QUICK_BANNER = (":::{warning}\nQuick build: small settings (few trials, short runs, the small data sets). These are "
                "not the paper-scale results; `make book` builds those from the committed models.\n:::")


def _plain(markdown: str, limit: int = 220) -> str:
    """A markdown cell as plain text, cut at a word boundary (for an image's alt text)."""
    lines = markdown.strip().split("\n")
    head = re.sub(r"^#+\s*", "", lines[0]) if lines and lines[0].startswith("#") else ""
    body = "\n".join(lines[1:] if head else lines)
    body = re.sub(r"\{ref\}`([^<`]*?)\s*<[^>]*>`", r"\1", body)
    body = re.sub(r"\$[^$]*\$", "", body)
    body = re.sub(r"[*`{}\[\]]|\(executed/[^)]*\)", "", body)
    body = " ".join(body.split())
    if len(body) > limit:
        body = body[:limit].rsplit(" ", 1)[0] + " ..."
    return f"{head}. {body}" if head and body else head or body


def set_alt_texts(nb: nbformat.NotebookNode) -> None:
    """Give every figure output an alt text (myst-nb's ``mystnb.image.alt``): its caption (``mystnb.figure``), else
    the figure's name and the first sentence of the text above it, instead of the image's file path."""
    last_md = ""
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            last_md = _plain(cell.source)
            continue
        if not any("image/png" in o.get("data", {}) for o in cell.get("outputs", [])):
            continue
        caption = cell.metadata.get("mystnb", {}).get("figure", {}).get("caption", "")
        m = re.search(r'save(?:d)?_figure\((?:[^,()]+,\s*)?[f]?"([^"]+)"', cell.source)
        name = m.group(1).replace("_", " ") if m else "figure"
        alt = _plain(caption) if caption else f"{name}: {last_md}" if last_md else name
        cell.metadata.setdefault("mystnb", {}).setdefault("image", {})["alt"] = alt


def run_scale(params: dict, declared: dict) -> tuple[str, str | None, Path | None]:
    """What a notebook run with the injected ``params`` is (papermill's ``inspect_notebook`` gives the ``declared``
    defaults): "paper" when every value is the notebook's default (``continue_training`` aside), "quick" with
    ``quick=True``, else "custom (...)"; the banner its page shows (none at paper scale) and where its results go
    (None: where the notebook writes them; a custom run writes to results/custom/, never over the committed
    paper-scale results)."""
    def default(name: str) -> object:
        try:
            return ast.literal_eval(declared[name]["default"])
        except (KeyError, ValueError, SyntaxError):
            return object()

    if params.get("quick") is True:
        return "quick", QUICK_BANNER, None
    changed = {k: v for k, v in params.items() if k != "continue_training" and v != default(k)}
    if not changed:
        return "paper", None, None
    text = ", ".join(f"{k}={v!r}" for k, v in sorted(changed.items()))
    banner = (f":::{{warning}}\nCustom parameters ({text}): not the paper-scale results, and not written over "
              "them (this run's results are in `results/custom/`).\n:::")
    return f"custom ({text})", banner, ROOT / "results" / "custom"


def hide_injected_parameters(path: Path, quick: bool = False, banner: str | None = None) -> None:
    """Tag papermill's injected cell ``remove-cell``; in a quick or custom build, put a visible banner under the
    title (``banner``, default the quick build's)."""
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        tags = cell.get("metadata", {}).get("tags", [])
        hide = "injected-parameters" in tags or (quick and "parameters" in tags)  # quick: its defaults do not apply
        if hide and "remove-cell" not in tags:
            tags.append("remove-cell")
    set_alt_texts(nb)
    if quick and not any("quick-banner" in c.get("metadata", {}).get("tags", []) for c in nb.cells):
        cell = nbformat.v4.new_markdown_cell(banner or QUICK_BANNER, metadata={"tags": ["quick-banner"]})
        nb.cells.insert(1, cell)
    nbformat.write(nb, path)


RUN = "run.json"
"""The last run as a whole (``--out``): its wall time, workers and notebooks, for the execution-status page."""
STATUS = "status.json"
"""The execution record of the notebooks in ``--out`` (the book's execution-status page, tools/make_status.py)."""


def environment() -> dict:
    """Where the notebooks ran: date, git commit (and whether the tree had changes), Python and the versions of the
    packages the results depend on, the machine (cores, CPU model)."""
    def git(*cmd: str) -> str:
        try:
            return subprocess.run(["git", *cmd], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            return ""

    cpu = ""
    try:
        cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                    if ln.startswith("model name")), "")
    except OSError:
        pass
    versions = {}
    for pkg in ("torch", "mujoco", "numpy", "geoopt", "numba", "papermill"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = "not installed"
    return {"date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "commit": git("rev-parse", "--short", "HEAD"), "dirty": bool(git("status", "--porcelain", "--",
                                                                          "rolnn", "notebooks")),
            "python": platform.python_version(), "versions": versions, "cores": os.cpu_count(),
            "cpu": cpu or platform.processor(), "platform": platform.platform()}


def record_status(out: Path, name: str, seconds: float, scale: str, passed: bool, error: str = "") -> dict:
    """Add one notebook's run (name, seconds, scale, pass/fail, the error's last line, the environment) to
    ``out / STATUS``; a notebook run again replaces its entry. Returns the record."""
    path = out / STATUS
    try:
        status = json.loads(path.read_text()) if path.is_file() else {}
    except ValueError:
        status = {}  # a torn record is rebuilt from the runs that follow
    status[name] = {"seconds": round(float(seconds), 1), "scale": scale, "passed": bool(passed),
                    "error": error.strip().splitlines()[-1][:300] if error.strip() else "", **environment()}
    tmp = path.with_name(STATUS + ".tmp")
    tmp.write_text(json.dumps(dict(sorted(status.items())), indent=2) + "\n")
    os.replace(tmp, path)
    return status[name]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--full", action="store_true", help="paper-scale parameters (the notebooks' defaults)")
    ap.add_argument("--out", type=Path, default=ROOT / "book" / "executed")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NAME=VALUE",
                    help="extra papermill parameter (a Python literal), e.g. -p continue_training=False")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="notebooks executed side by side (Dask LocalCluster; 1: one after the other in this "
                         "process). Default: min(2, cores)")
    ap.add_argument("notebooks", nargs="*", type=Path, help="default: notebooks/*.ipynb")
    args = ap.parse_args(argv)
    notebooks = args.notebooks or sorted((ROOT / "notebooks").glob("[0-9]*.ipynb"))
    try:
        ensure_folder(args.out, f"--out {args.out}")
    except NotADirectoryError as err:
        ap.error(str(err))
    params = {} if args.full else {"quick": True}
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep or not name.isidentifier():
            ap.error(f"-p {item!r}: write NAME=VALUE, e.g. -p n_trials=3")
        try:
            params[name] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            ap.error(f"-p {item!r}: the value must be a Python literal (True, 3, 0.5, 'paper'); quote strings")
    # each notebook gets the parameters it declares; a name that none declares is an error (papermill only warns)
    inspected = {nb: pm.inspect_notebook(str(nb)) for nb in notebooks}
    declared = {nb: set(p) for nb, p in inspected.items()}
    unknown = sorted(set(params) - set().union(*declared.values()))
    if unknown:
        valid = {nb.name: sorted(names) for nb, names in declared.items()}
        ap.error(f"no notebook has the parameter(s) {unknown}; the parameters are {valid}")
    total = time.perf_counter()
    jobs = []
    for nb in notebooks:
        mine = {k: v for k, v in params.items() if k in declared[nb]}
        scale, banner, results = run_scale(mine, inspected[nb])
        jobs.append(Job(nb, args.out / nb.name, mine, scale, banner, None if results is None else str(results)))
    workers = max(1, min(args.workers, len(jobs)))
    label = "full" if args.full else "quick"
    failed, warm = run_jobs(jobs, workers, label) if workers > 1 else (run_in_process(jobs, label), {})
    wall = time.perf_counter() - total
    print(f"[papermill] {len(notebooks)} notebooks in {wall:.1f} s on {workers} worker{'s' * (workers > 1)}")
    (args.out / RUN).write_text(json.dumps({"wall_seconds": round(wall, 1), "workers": workers,
                                            "notebooks": [nb.stem for nb in notebooks],
                                            "warm_up_seconds": warm}, indent=2) + "\n")
    if failed:
        raise SystemExit(f"[papermill] failed: {', '.join(failed)} (see book/executed/{STATUS})")
    return 0


@dataclass
class Job:
    """One notebook to execute: where its executed copy goes, its parameters, its scale and banner, and the results
    folder of a custom run (None: where the notebook's scale writes)."""

    nb: Path
    out: Path
    params: dict
    scale: str
    banner: str | None
    results: str | None


CHAPTERS = all_chapters()
"""The book's chapters (:mod:`rolnn.chapters`, registered from each system's folder): what each reads, needs and
takes."""

DEPENDS = {stem: ch.depends for stem, ch in CHAPTERS.items() if ch.depends}
"""Notebooks that read results another writes in the same build (chapter 02 quotes 01's data table, 02b reads 02's
training.json): a parallel run starts them after those."""

WARM_UP = {stem: ch.warm_up for stem, ch in CHAPTERS.items() if ch.warm_up}
"""The parts of :mod:`rolnn.warmup` (compiled kernels, data sets) each notebook uses: a parallel run builds each
part once, as a task of its own, and starts a notebook after the parts it needs."""


EXPECTED_SECONDS = {stem: ch.seconds for stem, ch in CHAPTERS.items()}
"""Seconds per notebook at paper scale after the warm-up (one at a time on a fresh clone, measured): the order of a run
where ``--out`` holds no record of an earlier one (the longest first)."""


def warm_up(part: str, quick: bool, env: dict[str, str]) -> tuple[float, str, str]:
    """Build one part of :mod:`rolnn.warmup` in a worker: (seconds, "", the error or ""). The empty second entry is
    what a notebook waiting for it reads as "did not fail": a failed part is built by the notebooks themselves."""
    os.environ.update(env)
    torch.set_num_threads(1)  # torch came with this module (the chapter registry): its threads as the kernels'
    t0 = time.perf_counter()
    try:
        return warmup.build(part, quick), "", ""
    except Exception as exc:  # noqa: BLE001 - the notebooks that need it then build it themselves
        return time.perf_counter() - t0, "", f"{type(exc).__name__}: {exc}"


def execute(job: Job, env: dict[str, str], *after: object) -> tuple[float, str]:
    """Execute one notebook with papermill (in a Dask worker, or in this process): (seconds, the error or "").
    ``env`` is set for its kernel (one thread per library where notebooks run side by side); ``after``: the
    results of the jobs it waits for (Dask passes them, unused)."""
    failed = [a[1] for a in after if a[1]]  # a notebook it reads failed (a warm-up part never says so)
    if failed:
        return 0.0, f"skipped: a notebook it reads failed ({failed[0].splitlines()[-1][:200]})"
    saved = {k: os.environ.get(k) for k in [*env, "ROLNN_RESULTS"]}
    os.environ.update(env)
    if job.results is not None:  # never over the committed paper-scale results
        os.environ["ROLNN_RESULTS"] = job.results
    t0 = time.perf_counter()
    try:
        pm.execute_notebook(str(job.nb), str(job.out), parameters=job.params, cwd=str(job.nb.parent),
                            progress_bar=False, kernel_name="python3")
        return time.perf_counter() - t0, ""
    except Exception as exc:  # noqa: BLE001 - reported per notebook, the run fails at the end
        return time.perf_counter() - t0, f"{type(exc).__name__}: {exc}"
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def finish(job: Job, seconds: float, error: str, label: str) -> bool:
    """Record a finished notebook (hide its injected cell, its status) and print it; True if it passed."""
    out = job.out.parent
    if error:
        record_status(out, job.nb.stem, seconds, job.scale, False, error)
        print(f"[papermill] {job.nb.name} ({label}) FAILED after {seconds:.1f} s: {error.splitlines()[-1][:300]}",
              flush=True)
        return False
    hide_injected_parameters(job.out, quick=job.scale != "paper", banner=job.banner)
    record_status(out, job.nb.stem, seconds, job.scale, True)
    print(f"[papermill] {job.nb.name} ({label}): {seconds:.1f} s", flush=True)
    return True


def run_in_process(jobs: list[Job], label: str) -> list[str]:
    """One notebook after the other in this process; stops at the first failure (its name returned)."""
    for job in jobs:
        print(f"[papermill] {job.nb.name} ({label}) ...", flush=True)
        if not finish(job, *execute(job, {}), label):
            return [job.nb.name]
    return []


def run_jobs(jobs: list[Job], workers: int, label: str) -> tuple[list[str], dict[str, float]]:
    """The notebooks as Dask tasks on a LocalCluster of ``workers`` single-threaded processes (each kernel gets
    one thread per library, :data:`rolnn.runner.SINGLE_THREAD_ENV`), the longest first by the last
    run's record (``execution_status.json``), each after the notebooks it reads (:data:`DEPENDS`). Every notebook
    runs (one failing does not stop the others, except those that wait for it); returns the names that failed and
    the seconds of each warm-up part that was built."""
    from dask.distributed import Client, LocalCluster, as_completed

    from rolnn.runner import SINGLE_THREAD_ENV

    try:
        last = json.loads((jobs[0].out.parent / STATUS).read_text())
    except (OSError, ValueError):
        last = {}
    names = {j.nb.stem for j in jobs}

    def weight(stem: str) -> float:  # its own last time plus the longest chain of notebooks that wait for it
        after = [d for d, deps in DEPENDS.items() if stem in deps and d in names]
        own = last.get(stem, {}).get("seconds", EXPECTED_SECONDS.get(stem, 60.0))
        return own + max((weight(d) for d in after), default=0.0)

    quick = all(j.scale == "quick" for j in jobs)
    parts = sorted({p for j in jobs for p in WARM_UP.get(j.nb.stem, ())}, key=lambda p: -warmup.PARTS.get(p, 30))
    futures, by_name = {}, {}
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        # imported from its file (not as a script) this module pickles by name: the workers must find it too
        client.run(exec, f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})")
        # the warm-up parts first (the longest first), each once; a notebook starts after the parts it needs
        built = {p: client.submit(warm_up, p, quick, SINGLE_THREAD_ENV, key=f"warm-up-{p}", pure=False,
                                  priority=int(1e6 - warmup.PARTS.get(p, 30))) for p in parts}
        pending = list(jobs)
        while pending:  # submit each after the notebooks it depends on (present in this run)
            ready = [j for j in pending if all(d in by_name or d not in names for d in DEPENDS.get(j.nb.stem, ()))]
            # idle workers start what arrives first: submit the longest chains first, not only with a priority
            ready.sort(key=lambda j: -weight(j.nb.stem))
            for job in ready:
                deps = [by_name[d] for d in DEPENDS.get(job.nb.stem, ()) if d in by_name]
                deps += [built[p] for p in WARM_UP.get(job.nb.stem, ())]
                fut = client.submit(execute, job, SINGLE_THREAD_ENV, *deps, key=f"nb-{job.nb.stem}",
                                    priority=int(weight(job.nb.stem)), pure=False)  # the longest chain first
                futures[fut], by_name[job.nb.stem] = job, fut
                pending.remove(job)
                print(f"[papermill] {job.nb.name} ({label}) queued", flush=True)
        parts_of = {fut: part for part, fut in built.items()}
        failed, warm = [], {}
        for fut in as_completed([*built.values(), *futures]):
            if fut in parts_of:
                seconds, _, error = fut.result()
                if not error:
                    warm[parts_of[fut]] = round(seconds, 1)
                print(f"[papermill] warm-up {parts_of[fut]}: " + (f"{seconds:.1f} s" if not error else
                      f"failed ({error[:200]}); the notebooks build it"), flush=True)
                continue
            job = futures[fut]
            try:
                seconds, error = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker lost, or a notebook it waited for failed
                seconds, error = 0.0, f"{type(exc).__name__}: {exc}"
            if not finish(job, seconds, error, label):
                failed.append(job.nb.name)
    return failed, warm


if __name__ == "__main__":
    sys.exit(main())
