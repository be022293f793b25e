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
    assert status_badge(measured[2]) == "{bdg-success}`reproduced` reproduced (model at epoch 10)"
    assert status_badge(rows[0]) == "{bdg-secondary}`not measured`"
    assert status_badge(findings[0][1]) == "{bdg-secondary}`undecided`"
