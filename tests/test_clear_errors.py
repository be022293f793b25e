"""The smaller probes of the reliability review: each wrong input fails early, names the path or value and says what
to do (each test failed before its fix: a silent drop, a bare JSONDecodeError, the cwd, a crash deep inside)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _make_claims(monkeypatch, results: Path):
    monkeypatch.setenv("ROLNN_RESULTS", str(results))
    spec = importlib.util.spec_from_file_location("make_claims", ROOT / "tools" / "make_claims.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "QUICK", False)
    return mod


def test_the_claims_page_names_missing_empty_and_truncated_results(tmp_path, monkeypatch):
    mc = _make_claims(monkeypatch, tmp_path)
    assert mc.load("iss") == (None, "missing")  # main() warns and lists it on the page (no silent drop)
    (tmp_path / "iss.json").write_text('{"quick": false, "claims": [')
    with pytest.raises(ValueError, match=r"iss\.json is not valid JSON .*git checkout -- "):
        mc.load("iss")
    with pytest.raises(SystemExit, match=r"iss\.json holds no claims or diagnoses"):
        mc.chapter_records("iss", {})
    src = (ROOT / "tools" / "make_claims.py").read_text()
    assert "Not in this build" in src and "missing.append(name)" in src


def test_empty_or_file_valued_folders_are_refused_or_default(tmp_path, monkeypatch):
    from rolnn import paths

    monkeypatch.chdir(tmp_path)
    for var, fn, default in (("ROLNN_CACHE", paths.cache_dir, ROOT / "data" / "generated"),
                             ("ROLNN_RESULTS", paths.results_dir, ROOT / "results")):
        monkeypatch.setenv(var, "")  # before: the current folder (a notebook run wrote 31 MB into notebooks/)
        assert fn() == default and not any(tmp_path.iterdir())
        monkeypatch.setenv(var, str(tmp_path / "a_file"))
        (tmp_path / "a_file").write_text("x")
        with pytest.raises(NotADirectoryError, match=rf"\${var} .*a_file is a file, not a folder"):
            fn()
        (tmp_path / "a_file").unlink()
    monkeypatch.setenv("ROLNN_RESULTS", str(tmp_path / "r"))
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "quick").write_text("x")
    with pytest.raises(NotADirectoryError, match="quick is a file"):
        paths.results_dir(quick=True)


def test_train_out_that_is_a_file_is_refused_before_any_data(tmp_path, capsys):
    from rolnn.__main__ import main

    f = tmp_path / "out.txt"
    f.write_text("x")
    with pytest.raises(SystemExit) as exc:
        main(["train", "--out", str(f / "run"), "--max-minutes", "0.01"])
    assert exc.value.code == 2 and "is a file, not a folder" in capsys.readouterr().err


def test_a_cache_entry_that_is_a_folder_fails_before_simulating(tmp_path, monkeypatch):
    from rolnn.systems.pendulum import data
    from rolnn.systems.pendulum.config import QUICK_TEST_SET
    from rolnn.systems.pendulum.mechanics import PendulumParams

    path = data.cache_path(QUICK_TEST_SET, PendulumParams(), tmp_path)
    path.mkdir(parents=True)
    monkeypatch.setattr(data, "_simulate", lambda *a, **k: pytest.fail("simulated although the save must fail"))
    with pytest.raises(IsADirectoryError, match="is a folder, not a file: move it away"):
        data.generate_dataset(QUICK_TEST_SET, PendulumParams(), directory=tmp_path, progress=False)


def test_load_pretrained_names_a_bad_dtype_and_an_unknown_run():
    from rolnn.core.model import load_pretrained

    for dtype in (torch.float16, torch.bfloat16, torch.int64):  # before: "lu_cpu not implemented for Half", ...
        with pytest.raises(ValueError, match="dtype must be torch.float64 .* or torch.float32"):
            load_pretrained("pendulum", "final", dtype=dtype)
    with pytest.raises(FileNotFoundError, match=r"no run 'nosuch' with snapshots .* the committed runs are \[.*"
                                                r"'pendulum'"):
        load_pretrained("nosuch", "best-available")


def test_encode_refuses_an_overflowing_state_and_reduce_a_wrong_shape():
    from rolnn.core.model import load_pretrained

    model = load_pretrained("pendulum", "final")
    with pytest.raises(ValueError, match="the encoder overflows on q"):
        model.encode(torch.full((1, model.n), 1e300, dtype=torch.float64))
    nan = model.encode(torch.full((1, model.n), math.nan, dtype=torch.float64))  # a diverged run stays NaN
    assert torch.isnan(nan).all()
    q = torch.zeros(2, model.n, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"q and qd must have the same shape"):
        model.reduce(q, torch.zeros(1, model.n, dtype=torch.float64))
    with pytest.raises(ValueError, match=rf"qd must have shape \(batch, {model.n}\)"):
        model.reduce(q, torch.zeros(2, 3, dtype=torch.float64))


def test_a_tabulated_reference_checks_its_period_and_rests_past_its_end():
    from rolnn.control.references import TabulatedReference

    q = np.linspace(0, 1, 5)[:, None] * np.ones((1, 2))
    qd = np.ones((5, 2))
    for dt in (0.0, math.nan, -1e-3, math.inf):
        with pytest.raises(ValueError, match="dt must be a positive finite sampling period"):
            TabulatedReference(dt, q, qd, qd)
    ref = TabulatedReference(0.1, q, qd, qd)
    assert np.array_equal(ref(0.4)[1], qd[-1])  # the last sample itself
    q_end, qd_end, qdd_end = ref(2.0)  # before: q held but qd = qdd = 1 (a moving set point that does not move)
    assert np.array_equal(q_end, q[-1]) and not qd_end.any() and not qdd_end.any()


def test_a_failed_puppet_rendering_says_why_in_the_figure(monkeypatch):
    from rolnn.systems.puppet import plots

    class Run:
        error = None

    class Puppet:
        n_body, n_points = 6, 2

        class params:
            timestep = 0.01

    times = [0.0, 0.1]
    monkeypatch.setattr(plots, "frame_states", lambda r, t, dt, every: (np.zeros((2, 7)), np.zeros((2, 6))))
    monkeypatch.setattr(plots, "render_states", lambda qpos: (None, "egl: no display; osmesa: not installed"))
    target = type("T", (), {"qpos": np.zeros(7), "q": np.zeros(6)})()
    with pytest.warns(UserWarning, match="could not be rendered .*egl: no display"):
        fig = plots.plot_regulation_frames(Puppet(), [Run()], [target], times, 1, ["reference 1"])
    assert fig.render_failure.startswith("egl: no display")
    assert any("keypoints, not a rendering: egl" in t.get_text() for t in fig.texts)


def test_a_truncated_sweep_summary_or_task_result_names_the_file(tmp_path):
    from rolnn.systems.pendulum.sweep import gather, merge_into_summary

    summary = tmp_path / "orthogonality.json"
    summary.write_text('{"exact": {')
    with pytest.raises(ValueError, match=r"orthogonality\.json is not valid JSON .*sweep gather"):
        merge_into_summary(summary, exact={"x": 1})
    (tmp_path / "task").mkdir()
    (tmp_path / "task" / "result.json").write_text("{")
    with pytest.raises(ValueError, match=r"result\.json is not valid JSON"):
        gather(tmp_path)


def test_an_install_that_is_not_editable_names_the_cause(monkeypatch, tmp_path):
    from rolnn import paths
    from rolnn.core import checkpoints

    monkeypatch.setattr(paths, "_PKG_ROOT", tmp_path / "site-packages")  # no pyproject.toml above the package
    monkeypatch.chdir(tmp_path)
    assert paths.project_root() == tmp_path
    with pytest.raises(FileNotFoundError, match=r"not as an editable install .*pip install -e \."):
        checkpoints.best_snapshot("pendulum")
    assert json.dumps(paths.root_hint())  # a plain string for every message that names a missing artefact
