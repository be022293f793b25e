"""The developer tooling a reader uses: `make lab` opens the notebooks, also where the user is root."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_make_lab_allows_root_only_where_the_user_is_root():
    make = shutil.which("make")
    if make is None:
        pytest.skip("make is not installed")
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}  # under make test
    cmd = subprocess.run([make, "--no-print-directory", "-n", "lab", "STAMP="], cwd=ROOT, capture_output=True,
                         text=True, check=True, env=env)
    line = next(ln for ln in cmd.stdout.splitlines() if "jupyter lab" in ln)
    assert "jupyter lab notebooks/" in line
    assert ("--allow-root" in line) == (os.getuid() == 0)


@pytest.mark.slow
def test_jupyterlab_starts_headless_and_lists_the_notebooks(tmp_path):
    jupyter = Path(sys.executable).with_name("jupyter")
    pytest.importorskip("jupyterlab")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    token = secrets.token_hex(16)
    flags = ["--allow-root"] if os.getuid() == 0 else []
    env = {**os.environ, "JUPYTER_RUNTIME_DIR": str(tmp_path / "runtime"), "JUPYTER_CONFIG_DIR": str(tmp_path / "cfg")}
    log = (tmp_path / "lab.log").open("w")
    proc = subprocess.Popen([str(jupyter), "lab", "notebooks/", "--no-browser", f"--port={port}", "--ip=127.0.0.1",
                             f"--IdentityProvider.token={token}", *flags], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=log)
    try:
        url = f"http://127.0.0.1:{port}/api/contents/?token={token}"
        deadline, listing = time.monotonic() + 90, None
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(url, timeout=5) as r:
                    listing = json.loads(r.read())
                break
            except OSError:
                time.sleep(0.5)
        if listing is None:
            pytest.fail(f"JupyterLab did not answer on port {port}: {(tmp_path / 'lab.log').read_text()[-2000:]}")
        names = {c["name"] for c in listing["content"]}
        if "notebooks" in names:  # the server's root is the project (a directory argument did not move it)
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/contents/notebooks?token={token}",
                                        timeout=5) as r:
                names = {c["name"] for c in json.loads(r.read())["content"]}
        assert {p.name for p in (ROOT / "notebooks").glob("[0-9]*.ipynb")} <= names
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def _tool(name: str) -> object:
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_execution_status_records_each_run_and_the_page_shows_it(tmp_path):
    run_nb, make_status = _tool("run_notebooks"), _tool("make_status")
    ok = run_nb.record_status(tmp_path, "02_learning", 68.04, "paper", True)
    assert ok["passed"] and ok["seconds"] == 68.0 and ok["versions"]["torch"].startswith("2.13")
    assert ok["cores"] == os.cpu_count() and ok["commit"] and ok["date"].endswith("UTC")
    run_nb.record_status(tmp_path, "03_regulation", 5.0, "quick", False, "Traceback ...\nValueError: bad gain\n")
    run_nb.record_status(tmp_path, "02_learning", 70.0, "paper", True)  # a rerun replaces its entry
    status = json.loads((tmp_path / "status.json").read_text())
    assert set(status) == {"02_learning", "03_regulation"} and status["02_learning"]["seconds"] == 70.0
    assert status["03_regulation"]["error"] == "ValueError: bad gain"
    page = make_status.status_page(status)
    assert "| [02_learning](executed/02_learning) | paper | passed | 70 |" in page
    assert "FAILED: ValueError: bad gain" in page and "Total: 75 s" in page and "torch 2.13" in page
    assert "missing" in make_status.status_page({})
    run = {"wall_seconds": 41.0, "workers": 2, "notebooks": ["02_learning", "03_regulation"]}
    assert "2 notebooks on 2 workers side by side (Dask, one thread each) in 41 s" in make_status.status_page(
        status, run)


def _tiny_notebook(path: Path, code: str) -> None:
    import nbformat

    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("quick = False", metadata={"tags": ["parameters"]}),
                nbformat.v4.new_code_cell(code)]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, path)


def test_notebooks_run_side_by_side_in_dependency_order_and_a_failure_fails_the_run(tmp_path, monkeypatch, capsys):
    """tools/run_notebooks.py --workers 2: Dask workers, one thread per library in each kernel, a notebook after
    those it reads (DEPENDS), every notebook run although one fails, and the run exits non-zero naming it."""
    run_nb = _tool("run_notebooks")
    log = tmp_path / "order.txt"
    stamp = ("import os, time\n"
             f"open({str(log)!r}, 'a').write(f\"{{NAME}} {{os.environ['OMP_NUM_THREADS']}}\\n\")\n")
    _tiny_notebook(tmp_path / "01_augmented_pendulum.ipynb", "import time; time.sleep(2)\n" +
                   stamp.replace("{NAME}", "01"))
    _tiny_notebook(tmp_path / "02_learning.ipynb", stamp.replace("{NAME}", "02"))
    _tiny_notebook(tmp_path / "03_regulation.ipynb", "raise ValueError('bad gain')")
    monkeypatch.setattr(run_nb, "hide_injected_parameters", lambda *a, **k: None)
    # a warm-up part runs once, before the notebooks that need it; one that fails does not skip them
    monkeypatch.setattr(run_nb, "WARM_UP", {"02_learning": ("no_such_part",)})
    out = tmp_path / "executed"
    with pytest.raises(SystemExit, match="failed: 03_regulation.ipynb"):
        run_nb.main(["--full", "--workers", "2", "--out", str(out),
                     *(str(tmp_path / f) for f in ("01_augmented_pendulum.ipynb", "02_learning.ipynb",
                                                  "03_regulation.ipynb"))])
    assert log.read_text().split("\n")[:2] == ["01 1", "02 1"]  # 02 waited for 01; one thread in each kernel
    assert "warm-up no_such_part: failed (ValueError: unknown warm-up part" in capsys.readouterr().out
    status = json.loads((out / "status.json").read_text())
    assert status["01_augmented_pendulum"]["passed"] and status["02_learning"]["passed"]
    assert not status["03_regulation"]["passed"] and "bad gain" in status["03_regulation"]["error"]
    assert json.loads((out / "run.json").read_text())["workers"] == 2


def test_the_claims_page_counts_each_control_claim_over_the_seeds():
    make_claims = _tool("make_claims")

    def run(seed: int, ok: bool) -> dict:
        return {"run": f"pendulum_x_s{seed}", "model": "final", "epoch": 3000,
                "claims": [{"claim": "RO-LNN tracks better than PD", "reproduced": ok, "numbers": f"0.{seed} vs 0.5"},
                           {"claim": "the hybrid is lowest", "reproduced": False, "numbers": "a | b"}]}

    data = {"n_trials": 10, "change": "x", "n_seeds": 3, "holds": {"RO-LNN tracks better than PD": 2,
                                                                   "the hybrid is lowest": 0},
            "runs": {"0": run(0, True), "1": run(1, False), "2": run(2, True)}}
    lines = make_claims.seed_section(data, "paper scale")
    assert "| RO-LNN tracks better than PD | 2 of 3 | 0.0 vs 0.5 | 0.1 vs 0.5 | 0.2 vs 0.5 |" in lines
    assert any(line.startswith("| the hybrid is lowest | 0 of 3 |") and "a \\| b" in line for line in lines)
    assert make_claims.seed_section({**data, "holds": {}}, "x") == []


def test_the_verdict_lists_the_papers_claims_in_order_and_keeps_the_rest_as_findings():
    from rolnn.evaluation.claims import PAPER_CLAIMS, paper_claim_rows, status_badge

    def rec(claim: str, ok: bool | None, source: str = "executed/x", status: str | None = None) -> dict:
        return {"claim": claim, "reproduced": ok, "numbers": "1 vs 2", "source": source,
                **({"status": status} if status else {})}

    results = {"tracking": [rec("RO-LNN (paper gains) tracks better than PD", False),
                            rec("diagnosis (ours): the references", None)],
               "puppet": [rec("the RO-LNN underactuated lift regulates it", False),
                          rec("the RO-LNN underactuated lift regulates it [adopted set-up: b]", True,
                              status="reproduced (model at epoch 10)")]}
    rows, findings = paper_claim_rows(results)
    assert len(rows) == len(PAPER_CLAIMS) + 1  # the puppet's claim on two set-ups
    assert [r["results"] for r in rows][:2] == [c[0] for c in PAPER_CLAIMS][:2]  # the paper's order
    measured = [r for r in rows if r["claim"] is not None]
    assert [r["statement"].endswith("[adopted set-up: b]") for r in measured] == [False, False, True]
    assert findings == [("tracking", results["tracking"][1])]
    assert status_badge(measured[0]) == "{bdg-danger}`not reproduced`"
    assert status_badge(measured[2]) == "{bdg-success}`reproduced` (model at epoch 10)"
    assert status_badge(rows[0]) == "{bdg-secondary}`not measured`"
    assert status_badge(findings[0][1]) == "{bdg-secondary}`undecided`"


def test_the_book_check_finds_uncaptioned_figures_and_long_floats():
    check = _tool("check_book")
    page = ('<nav><img src="logo.png"></nav><article>'
            '<p>median max |x| / bound 0.02217951043142432, gain 1.25, 3.14159265; version 2.13.0</p>'
            '<div class="cell_input docutils container"><pre>x = 0.123456789</pre></div>'
            '<figure id="fig-a"><img src="a.png"><figcaption><p>Fig. 1: a caption</p></figcaption></figure>'
            '<div class="cell_output"><img src="b.png"></div>'
            '<span class="math notranslate">0.1234567890</span></article>')
    assert check.uncaptioned_images(page) == ["b.png"]  # the logo is outside the article
    assert check.long_numbers(page) == ["0.02217951043142432", "3.14159265"]  # not the code input, math, version
    assert check.long_numbers(page, max_digits=9) == ["0.02217951043142432"]
    out = ('<div class="output text_plain highlight-myst-ansi notranslate"><div class="highlight"><pre><span></span>'
           "PosixPath('/x/book/figures/a.png')</pre>")
    assert check.BARE_OUTPUT.findall(out) == ["PosixPath('/x/book/figures/a.png')"]  # save_figure's return value


def test_the_book_check_finds_a_table_or_block_wider_than_its_column(tmp_path):
    """The layout probe the check's server appends to every page, in real headless Chromium at the check's window:
    a 30-column table and a long printed line overflow their column, a narrow table and a long code input do not
    count."""
    check = _tool("check_book")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (.ci/run installs it)")
    row = "".join(f"<td>column {i} with words</td>" for i in range(30))
    pages = {
        "wide.html": f'<article><div class="table-wrapper" style="overflow-x:auto"><table><tr>{row}</tr></table>'
                     '</div><div class="cell_output"><div class="output stream"><pre style="overflow-x:auto">'
                     + "x" * 400 + "</pre></div></div></article>",
        "narrow.html": '<article><table><tr><td>a</td><td>b</td></tr></table><div class="cell_input">'
                       '<pre style="overflow-x:auto">' + "y" * 400 + "</pre></div></article>",
    }
    for name, body in pages.items():
        (tmp_path / name).write_text(f"<html><body style='width:800px'>{body}</body></html>")
    server, port = check.serve(tmp_path)
    try:
        wide, _ = check.load(chromium, f"http://127.0.0.1:{port}/wide.html", tmp_path)
        narrow, _ = check.load(chromium, f"http://127.0.0.1:{port}/narrow.html", tmp_path)
    finally:
        server.shutdown()
        server.server_close()
    found = check.overflowing(wide)
    assert len(found) == 2 and found[0].startswith("table ") and found[1].startswith("pre "), found
    assert check.overflowing(narrow) == []
    assert check.overflowing("<html></html>") is None  # the probe did not run: the check says so


PAPER_SNIPPET = r"""
\newtheorem{theorem}{Theorem}
\section{Intro}\label{sec:intro}
\begin{equation}a = b\end{equation}
\begin{equation}\label{eq:one} c = d % \label{eq:commented}
\end{equation}
\subsection{Method}\label{sec:method}
\begin{align}
  \label{eq:loss} x &= y \nonumber \\
  &+ z \\
  u &= v \label{eq:row}
\end{align}
\begin{equation}\begin{aligned} p &= q \\ r &= s \end{aligned}\label{eq:aligned}\end{equation}
\begin{equation*}\label{eq:starred} e = f\end{equation*}
\begin{figure}\centering\caption{A loop.}\label{fig:loop}\end{figure}
\begin{theorem}\label{thm:iss} stable \begin{equation}\label{eq:in_thm} V \le 0\end{equation}\end{theorem}
\section*{Acknowledgments}
\appendix
\subsection{Gains}\label{appendix:gains}
\subsubsection{Pendulum}\label{appendix:pendulum}
"""


def test_the_paper_map_numbers_labels_as_the_compiled_paper_prints_them():
    pm = _tool("make_paper_map")
    got = {k: v["kind"] + " " + v["number"] for k, v in pm.number_labels(PAPER_SNIPPET).items()}
    assert got == {"sec:intro": "Sec. I", "eq:one": "eq. (2)", "sec:method": "Sec. I-A",
                   "eq:loss": "eq. (3)",  # a label on a \nonumber row goes to the row that carries the number
                   "eq:row": "eq. (4)", "eq:aligned": "eq. (5)", "eq:starred": "eq. ", "fig:loop": "Fig. 1",
                   "thm:iss": "Thm. 1", "eq:in_thm": "eq. (6)", "appendix:gains": "App. A",
                   "appendix:pendulum": "App. A1"}
    labels = {"loop": {"kind": "Fig.", "number": "1", "label": "fig:loop", "order": 0},
              "starred": {"kind": "eq.", "number": "", "label": "eq:starred", "order": 1}}
    page = pm.map_page(labels, {"loop": ["rolnn.plotting.plot_closed_loop_diagram"]}, {"loop": ["00_geometry"]})
    assert "(pm-loop)=\n**Fig. 1** `fig:loop`: code: {py:obj}`rolnn.plotting.plot_closed_loop_diagram`; shown in: " \
           "{doc}`executed/00_geometry`." in page
    assert "**eq. (unnumbered in the paper)** `eq:starred`: not implemented or shown in this book." in page
    assert pm.reference("loop", labels["loop"]) == "{ref}`1 <pm-loop>`"
    assert pm.reference("starred", labels["starred"]) == "{ref}`starred <pm-starred>`"


def test_the_map_links_its_code_to_an_api_page_of_every_object_with_its_source(tmp_path):
    pm = _tool("make_paper_map")
    src = ["a = 1", "class Box:", "    def inside(self):", "        def helper():", "            x = 1  # eq. one",
           "def top():", "    y = 2"]
    assert pm._owner("rolnn.pkg.__init__", src, 0) == "rolnn.pkg"  # above any definition: the package
    assert pm._owner("rolnn.m", src, 4) == "rolnn.m.Box.inside"  # a nested function counts as its method
    assert pm._owner("rolnn.m", src, 6) == "rolnn.m.top"
    impl = {"one": ["rolnn.core.model.ROLNN.loss", "rolnn.core.model"], "two": ["rolnn.control.classical.PD"]}
    page = pm.api_page(impl)
    assert ".. automodule:: rolnn.core.model\n\n.. autoclass:: rolnn.core.model.ROLNN\n   :members: loss" in page
    assert ".. autoclass:: rolnn.control.classical.PD" in page
    labels = {"one": {"kind": "eq.", "number": "(1)", "label": "eq:one", "order": 0}}
    assert "{py:mod}`rolnn.core.model`" in pm.map_page(labels, impl, {})
    with pytest.raises(ValueError, match="names nothing importable"):
        pm._resolve("rolnn.core.model.NoSuchThing")
    nb = tmp_path / "ch.ipynb"
    nb.write_text(json.dumps({"cells": [{"cell_type": "markdown", "source": ["see `rolnn.core.model.ROLNN`, the data "
                                                                              "folder `rolnn.no.such`"]}]}))
    named = pm.named_in_book([nb])
    assert "rolnn.core.model.ROLNN" in named and "rolnn.no.such" not in named
    assert ".. autoclass:: rolnn.core.model.ROLNN\n" in pm.api_page({}, named)
    # every object the committed map lists is importable, so that autodoc documents it and the link resolves
    committed = pm.implementations(set(pm.paper_labels(refresh=False)))
    assert sum(map(len, committed.values())) > 50
    for name in {o for objs in committed.values() for o in objs}:
        pm._resolve(name)


def test_the_api_pages_docstrings_escape_norm_bars_and_link_paper_labels():
    sys.path.insert(0, str(ROOT / "book" / "_ext"))
    try:
        import rolnn_docstrings
    finally:
        sys.path.pop(0)
    hooks = {}
    rolnn_docstrings.setup(type("App", (), {"connect": lambda self, ev, f: hooks.setdefault(ev, f)})())
    lines = ["Controllers (Sec. method_part1, method_part2): |x|, ``a|b``",
             "Eq. underactuated_torque_reconstruction: u", "see Sec. experiments:pendulum."]
    hooks["autodoc-process-docstring"](None, "function", "f", None, {}, lines)
    assert lines[0] == "Controllers (Sec. :ref:`III <pm-method_part1>`, :ref:`IV <pm-method_part2>`): \\|x\\|, ``a|b``"
    assert lines[1].startswith("Eq. :ref:`(") and "<pm-underactuated_torque_reconstruction>`: u" in lines[1]
    assert lines[2] == "see Sec. :ref:`V-A <pm-experiments-pendulum>`."


def test_the_committed_paper_label_table_covers_every_label_the_chapters_cite():
    import re

    table = json.loads((ROOT / "book" / "paper_labels.json").read_text())
    cited = set()
    for nb in (ROOT / "notebooks").glob("*.ipynb"):
        for cell in json.loads(nb.read_text())["cells"]:
            text = "".join(cell["source"]) if cell["cell_type"] == "markdown" else ""
            text += cell.get("metadata", {}).get("mystnb", {}).get("figure", {}).get("caption", "")
            cited |= set(re.findall(r"(?:eq\.|Eqs?\.|Sec\.|App\.|Figs?\.|Thm\.|Cor\.|Prop\.) \*([\w:\-]+)\*", text))
    assert cited and not cited - set(table), f"cited but not in book/paper_labels.json: {sorted(cited - set(table))}"
    assert all(v["number"] for k, v in table.items() if v["kind"] in ("Fig.", "Sec.", "Thm."))


def test_a_run_with_other_parameters_is_never_published_as_paper_scale():
    run_nb = _tool("run_notebooks")
    declared = {"quick": {"default": "False"}, "n_samples": {"default": "1000"},
                "continue_training": {"default": "False"}}
    assert run_nb.run_scale({}, declared) == ("paper", None, None)
    assert run_nb.run_scale({"n_samples": 1000, "continue_training": True}, declared)[0] == "paper"
    scale, banner, results = run_nb.run_scale({"n_samples": 20}, declared)  # before: overwrote results/*.json
    assert scale == "custom (n_samples=20)" and "not the paper-scale results" in banner
    assert results == ROOT / "results" / "custom"
    scale, banner, results = run_nb.run_scale({"quick": True, "n_samples": 20}, declared)
    assert scale == "quick" and banner == run_nb.QUICK_BANNER and results is None  # quick writes results/quick/


def test_the_book_refuses_to_quote_results_of_another_scale_or_model(tmp_path, monkeypatch):
    make_claims = _tool("make_claims")
    monkeypatch.setenv("ROLNN_RESULTS", str(tmp_path))
    (tmp_path / "iss.json").write_text(json.dumps({"quick": True, "claims": []}))  # a quick result where paper is due
    monkeypatch.setattr(make_claims, "QUICK", False)
    with pytest.raises(SystemExit, match="quick results, but this is a paper-scale build"):
        make_claims.load("iss")
    monkeypatch.setattr(make_claims, "QUICK", True)
    (tmp_path / "quick").mkdir()
    (tmp_path / "quick" / "iss.json").write_text(json.dumps({"quick": True, "variant": "paper", "claims": [],
                                                             "provenance": {"scale": "quick", "models": {}}}))
    assert make_claims.load("iss")[1] == "quick build, paper variant"  # read where the chapters wrote it

    from rolnn.systems.pendulum import report

    monkeypatch.setattr(report, "best_snapshot", lambda run: ("final", 4000))  # the coupled model trained on since
    with pytest.raises(ValueError, match=r"quotes the coupled model final.pt \(epoch 2000\).*epoch 4000.*make coupled"):
        report.stress_test_claims("regulation")


def test_results_record_their_models_and_the_book_refuses_them_once_a_model_changed(tmp_path, monkeypatch):
    """Issue 33.5: a chapter's results carry the sha256 of every checkpoint it loaded; the claims page refuses a
    results file whose model has changed since, or that names none, with what to rerun; the page lists each source."""
    import rolnn.core.model as model_module
    from rolnn.core.model import ROLNN, ModelConfig, loaded_models
    from rolnn.paths import check_provenance, write_results

    make_claims = _tool("make_claims")
    monkeypatch.setenv("ROLNN_RESULTS", str(tmp_path / "results"))
    monkeypatch.setattr(model_module, "_LOADED", {})  # only this test's loads (others' temporary files are gone)
    model = ROLNN.from_config(ModelConfig(), dtype=__import__("torch").float32)
    weights = model.save(tmp_path / "run" / "final.pt", manifest=tmp_path / "MANIFEST.json")
    ROLNN.load(weights, manifest=tmp_path / "MANIFEST.json")
    assert loaded_models()[str(weights.resolve())] == __import__("hashlib").sha256(weights.read_bytes()).hexdigest()
    write_results("iss", {"quick": True, "claims": []}, True)
    path = tmp_path / "results" / "quick" / "iss.json"
    data = json.loads(path.read_text())
    assert data["provenance"]["scale"] == "quick" and str(weights.resolve()) in data["provenance"]["models"]
    assert check_provenance(data, "iss.json") == []
    monkeypatch.setattr(make_claims, "QUICK", True)
    make_claims.SOURCES.clear()
    assert make_claims.load("iss")[0] is not None
    section = "\n".join(make_claims.sources_section())
    assert "quick" in section and data["provenance"]["models"][str(weights.resolve())][:12] in section
    # the model is retrained (another file under the same name): the page refuses the old numbers
    with __import__("torch").no_grad():
        next(model.parameters()).add_(1.0)
    model.save(weights, manifest=tmp_path / "MANIFEST.json")
    assert "has changed since" in check_provenance(data, "iss.json")[0]
    with pytest.raises(SystemExit, match=r"(?s)refuses to quote stale results.*has changed since.*rerun its chapter"):
        make_claims.load("iss")
    weights.unlink()
    with pytest.raises(SystemExit, match="no longer exists"):
        make_claims.load("iss")
    path.write_text(json.dumps({"quick": True, "claims": []}))  # written before provenance was recorded
    with pytest.raises(SystemExit, match="records no provenance"):
        make_claims.load("iss")


def test_the_claims_page_checks_each_seed_runs_snapshot(tmp_path, monkeypatch):
    make_claims = _tool("make_claims")
    import hashlib

    import rolnn.core.checkpoints as ck

    monkeypatch.setattr(ck, "checkpoint_dir", lambda: tmp_path)
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "final.pt").write_bytes(b"weights")
    (tmp_path / "r" / "final.json").write_text(json.dumps({"epoch": 3000}))
    sha = hashlib.sha256(b"weights").hexdigest()
    ok = {"runs": {"1": {"run": "r", "model": "final", "epoch": 3000, "model_sha256": sha}}}
    assert make_claims.seed_run_problems(ok, Path("s.json")) == []
    assert make_claims.seed_run_problems({"runs": {"1": {"run": "r", "model": "final", "epoch": 3000}}},
                                         Path("s.json")) == []  # no sha recorded (older file): by the epoch
    stale = {"runs": {"1": {"run": "r", "model": "final", "epoch": 2500}}}
    assert "has changed since" in make_claims.seed_run_problems(stale, Path("s.json"))[0]
    (tmp_path / "r" / "final.pt").write_bytes(b"retrained")
    assert "recipes claims" in make_claims.seed_run_problems(ok, Path("s.json"))[0]


def test_a_chapter_opens_with_its_verdict():
    """Each chapter glues chapter_verdict to the top of its page: one line per claim with its coloured status and
    numbers, and how many of its own findings hold; every notebook has the glued admonition and the glue call."""
    from rolnn.evaluation.claims import Claim, chapter_verdict

    claims = [Claim("RO-LNN regulates better than PD", False, "0.36 vs 0.50", "executed/03_regulation")]
    diag = [Claim("a", True, "x", "s").to_dict(), Claim("b", False, "y", "s").to_dict()]
    text = chapter_verdict(claims, diag)
    assert text.splitlines()[0] == ("- {bdg-danger}`not reproduced`: RO-LNN regulates better than PD "
                                    "(0.36 vs 0.50)")
    assert "1 of 2 hold" in text and "claims.md" in text
    assert "makes no claim" in chapter_verdict([])
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(nb.read_text())["cells"]
        assert "".join(cells[1]["source"]).startswith("````{admonition} The verdict of this chapter"), nb.name
        assert sum('glue("chapter_verdict"' in "".join(c["source"]) for c in cells) == 1, nb.name
