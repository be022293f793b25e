"""Notebooks: committed clean (no outputs, one `parameters` cell) and runnable under papermill."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9]*.ipynb"))


def check_augmented_pendulum(r: dict) -> None:
    counts = ("n_unforced", "n_regulation", "n_tracking")
    assert r["n_train_trajectories"] == sum(r["train_settings"][k] for k in counts)
    assert 0 <= r["energy_defect_max"] < 1e-4  # simulator, model and coordinates agree on energy
    assert r["mesh_peak_m"]["median"] < 0.1 < r["pend_peak_rad"]["median"]  # the mesh is the small part
    assert r["pca_rmse"]["3"] > r["pca_rmse"]["6"] > r["pca_rmse"]["12"] > 0
    if r["variant"] == "paper":  # block-diagonal h: the submanifold is flat in the mesh, PCA attains the floor
        assert r["pca3_over_floor"] <= 1.0 + 1e-9
    else:  # coupled: the pendulum bends it into the mesh coordinates; a linear 3-D reduction is worse
        assert r["pca3_over_floor"] > 1.0


def check_training(r: dict) -> None:
    assert 0 < r["epochs_reached"] <= r["epochs_planned"]
    assert all(v >= 0 for v in r["final_loss"].values())
    assert r["final_loss"]["total"] == pytest.approx(sum(v for k, v in r["final_loss"].items() if k != "total"))
    assert 0 < r["test_reconstruction_rmse"]["q"] < 1.0
    assert r["rollout_rmse_h10"]["q"] <= r["rollout_rmse_1s"]["q"]  # errors grow with the horizon
    for s in r["residual_angle_deg"].values():
        assert 0 <= s["q25_deg"] <= s["median_deg"] <= s["q75_deg"] <= 90
    assert "0" in r["residual_angle_deg"]
    dyn = r["dynamics_by_epoch"]  # the latent dynamics of the same snapshots
    assert set(dyn) == set(r["residual_angle_deg"]) and r["n_dynamics_states"] > 0
    for d in dyn.values():
        assert d["gravity_norm_ratio"] >= 0 and -1 <= d["gravity_cosine"] <= 1
        assert d["gravity_acceleration_error"] >= 0 and 0 <= d["acceleration_error"] <= d["acceleration_error_p90"]
        assert d["feedforward_error"] >= 0 and d["feedforward_nominal"] >= 0  # check (c) on the tracking circles


def _check_stats(stats: dict) -> None:
    for s in stats.values():
        for key in ("final", "time_average"):
            q = s[key]
            assert q["q25"] <= q["median"] <= q["q75"]
            assert q["q25"] >= 0


def check_regulation(r: dict) -> None:
    assert set(r["statistics"]) == {"rolnn", "linear_intrusive", "pd", "rolnn_designed"}
    _check_stats(r["statistics"])
    assert len(r["designed_gains"]["Kp"]) == 3 and min(r["designed_gains"]["Kd"]) > 0
    assert all(isinstance(c["reproduced"], bool) and c["numbers"] for c in r["claims"])
    assert r["statistics"]["pd"]["n_diverged"] == 0  # the model-free PD never diverges here
    split = r["setpoint_split"]  # the set points inside / outside the training data's joint range
    assert split["n_inside"] + split["n_outside"] == r["n_trials"] == len(split["inside"])
    rng = split["joint_range_rad"]
    assert all(lo < hi for lo, hi in zip(rng["low"], rng["high"], strict=True))
    assert set(split["median_final"]["inside"]) == set(r["statistics"])


def check_tracking(r: dict) -> None:
    assert set(r["statistics"]) == {"rolnn", "rolnn_designed", "hybrid", "linear_intrusive", "pd"}
    assert len(r["coverage"]) == r["n_trials"]
    assert all(0 <= c["fraction_outside"] <= 1 and c["max_speed_over_train"] >= 0 for c in r["coverage"])
    _check_stats(r["statistics"])
    assert len(r["circles"]) == r["n_trials"]
    for c in r["circles"]:
        assert 0.25 <= c["radius"] <= 0.8 and 0.5 <= c["frequency"] <= 3.0
    assert all(isinstance(c["reproduced"], bool) for c in r["claims"])


def check_orthogonality(r: dict) -> None:
    assert r["n_tasks"] >= 1 and all(e >= 1 for e in r["budget_epochs"])
    for c in r["claims"]:
        assert isinstance(c["reproduced"], bool) and c["numbers"] and c["claim"]


def check_geometry(r: dict) -> None:
    exact = {k: v for k, v in r["checks"].items() if "exactly_zero" in v}
    assert len(exact) >= 12 and r["all_identities_exact"] is True
    assert all(v["exactly_zero"] for v in exact.values())
    for name in ("rho_a", "rho_b"):  # Delta_perp does not vanish for reductions that are not M-orthogonal
        assert max(abs(x) for x in r["checks"][f"{name}: Delta_perp at a sample point"]["value"]) > 1e-3


def check_identities(r: dict) -> None:
    res = r["max_residuals"]
    assert len(res) >= 10
    for key, value in res.items():
        limit = 1e-5 if "finite differences" in key else 1e-10
        assert 0 <= value < limit, (key, value)
    for b in r["bounds"].values():
        assert 0 <= b["holds_fraction"] <= 1 and b["median_ratio"] >= 0
    assert 0 <= r["alpha_min_deg"]["min"] <= r["alpha_min_deg"]["median"] <= 90


def check_own_system(r: dict) -> None:
    assert r["epochs"] >= 1 and r["training_seconds"] > 0 and np.isfinite(r["final_loss"])
    assert 0 <= r["identity_residual"] < 1e-5  # rho o phi = id by construction (float32 weights)
    assert r["reconstruction_rmse"]["q"] >= 0 and r["motion_0.1s"] > 0 and r["rollout_rmse_q_0.1s"] >= 0
    assert len(r["latent_gains"]["Kp"]) == len(r["latent_gains"]["Kd"]) == 2
    assert all(k > 0 for k in r["latent_gains"]["Kp"] + r["latent_gains"]["Kd"])
    assert r["initial_error"] > 0 and set(r["final_error"]) == {"rolnn", "pd"}
    assert [c["reproduced"] for c in r["claims"]] == [r["rollout_rmse_q_0.1s"] < r["motion_0.1s"],
                                                       r["final_error"]["rolnn"] < r["final_error"]["pd"]]


def check_iss(r: dict) -> None:
    assert r["n_runs"] == len(r["runs"]) >= 2
    assert 0 <= r["n_held"] <= r["n_computable"] <= r["n_runs"] - r["n_diverged"]
    for run in r["runs"]:
        if run["diverged"]:
            continue
        assert run["delta_max"] >= 0 and run["delta_theta_max"] >= 0
        c = run["constants"]
        if c.get("computable"):
            assert c["v1"] > 0 and c["v1_prime"] > 0 and c["lambda"] > 0 and c["gamma"] > 0
            assert run["held"] == (run["max_ratio"] <= 1.0)


def check_puppet(r: dict) -> None:
    sc = r["scene"]
    assert sc["n_observed"] == 351 and sc["nv"] == 33
    assert sc["n_runs"] >= 3 and sc["simulation_seconds"] > 0
    assert 5 < sc["max_mean_keypoint_distance_mm"] < 500  # it moves, and stays bounded
    assert 1 <= sc["pca_components_99"] <= 351
    assert 0 < r["model_epoch"] <= r["epochs_planned"] == 4800 and r["training_hours"] > 0
    assert 0 <= r["reconstruction_mm"]["mean"] <= r["reconstruction_mm"]["p95"]
    assert len(r["gains"]["designed"]["Kd"]) == 6 and min(r["gains"]["designed"]["Kd"]) > 0
    assert len(r["references"]) == r["settings"]["n_references"]
    for ref in r["references"]:
        assert ref["distance_from_initial_mm"] > 5.0
        assert set(ref["controllers"]) == {"rolnn", "rolnn_paper_gains", "zero", "replay", "replay_miscalibrated"}
        for c in ref["controllers"].values():
            if not c["diverged"]:
                assert c["final_mm"] >= 0 and c["final_abs_u"] >= 0
        zero = ref["controllers"]["zero"]
        assert abs(zero["final_mm"] - zero["initial_mm"]) < 0.1 * zero["initial_mm"]  # u = 0 stays put
        # the exact replay ends on its reference (the run lasts as long as the settling that made it)
        assert r["settings"]["duration"] == r["settings"]["settle"]
        assert ref["controllers"]["replay"]["min_mm"] < 0.2 * zero["initial_mm"]
    assert all(isinstance(c["reproduced"], bool) and c["numbers"] for c in r["claims"])
    assert set(r["latent_term_scales"]) == {"potential", "damping", "coriolis", "input_per_unit"}
    assert all(v >= 0 for v in r["latent_term_scales"].values()) and r["weight_decay"] >= 0
    act = r["model_checks"]["actuation"]
    n_starts = 1 + r["settings"]["n_references"]  # the initial pose and each reference
    assert np.shape(act["cos"]) == np.shape(act["ratio"]) == (n_starts, 6) == (len(act["start_labels"]), 6)
    cos = np.array(act["cos"], dtype=float)  # None (a command that does not move the puppet) -> NaN
    scored = ~np.isnan(cos)
    assert act["n_scored"] == scored.sum() >= 4 * n_starts  # at most the two yaws go unscored per start
    assert np.all(np.abs(cos[scored]) <= 1) and np.all(np.array(act["ratio"], dtype=float)[scored] > 0)
    assert act["median_cos"] == pytest.approx(float(np.median(cos[scored])))
    assert np.all(np.array(act["effect_mm"])[scored] >= 0.01)
    pred = r["model_checks"]["prediction"]
    assert np.shape(pred["error_mm"]) == np.shape(pred["motion_mm"]) == (r["settings"]["n_references"],
                                                                          len(pred["horizons_s"]))
    assert np.all(np.asarray(pred["error_mm"]) >= 0) and max(pred["horizons_s"]) <= pred["seconds"]
    assert len(pred["initial_error_mm"]) == r["settings"]["n_references"]
    for e in r["model_checks"]["by_snapshot"]:
        assert -1 <= e["median_cos"] <= 1 and 0 <= e["epoch"] <= r["model_epoch"]
    from rolnn.evaluation.claims import puppet_regulation_claims

    # the stored verdicts are those of today's claim definitions on the stored references
    assert [c["reproduced"] for c in r["claims"][:3]] == [c.reproduced for c in puppet_regulation_claims(
        r["references"])]
    ad = r["adopted"]
    if ad is not None:  # the adopted ablation on the same test references; replays shared with the baseline
        assert [c["reproduced"] for c in r["claims"][3:]] == [c.reproduced for c in puppet_regulation_claims(
            ad["references"])]
        assert len(ad["references"]) == len(r["references"]) and ad["epoch"] > 0
        for own, base in zip(ad["references"], r["references"], strict=True):
            assert own["controllers"]["replay"] == base["controllers"]["replay"]
            assert own["distance_from_initial_mm"] == pytest.approx(base["distance_from_initial_mm"], rel=1e-9)
        assert len(r["claims"]) == 6 and all("adopted set-up" in c["claim"] for c in r["claims"][3:])
        assert 0 < ad["epoch"] <= ad["epochs_planned"] and ad["model"]["training_hours"] > 0
        assert set(ad["model"]["latent_term_scales"]) == set(r["latent_term_scales"])
        ad_act = ad["model_checks"]["actuation"]
        assert np.shape(ad_act["cos"]) == (n_starts, 6) and -1 <= ad_act["median_cos"] <= 1
        epochs = [e["epoch"] for e in ad["model_checks"]["by_snapshot"]]
        assert epochs == sorted(epochs) and all(0 <= e <= ad["epoch"] for e in epochs)
        assert not epochs or (epochs[-1] == ad["epoch"] and epochs[0] == 0)
        # the checks of the model each set of claims is measured on: the baseline's, then the adopted one's
        assert len(r["diagnoses"]) == 2 and "adopted set-up" in r["diagnoses"][1]["claim"]
        assert f"{ad_act['median_cos']:.2f}" in r["diagnoses"][1]["numbers"]
    else:
        assert len(r["claims"]) == 3 and len(r["diagnoses"]) == 1
    assert f"{r['model_checks']['actuation']['median_cos']:.2f}" in r["diagnoses"][0]["numbers"]


def check_puppet_ablations(r: dict) -> None:
    from rolnn.systems.puppet.ablations import ABLATIONS, BUDGET

    assert r["budget_epochs_x_horizon"] == BUDGET and set(r["ablations"]) | set(r["missing"]) == set(ABLATIONS)
    assert not set(r["ablations"]) & set(r["missing"])
    for name, a in r["ablations"].items():
        assert a["ablation"]["name"] == name and a["epochs"] * a["ablation"]["horizon"] == BUDGET
        cos = a["actuation"].get("median_cos")
        assert a["predictive"] == (cos is not None and cos > r["predictive_cos"])
        assert cos is None or -1 <= cos <= 1
        g = a["regulation"]
        assert len(g["final_mm"]) == len(g["initial_mm"]) >= 1 and a["validation_ratio"] >= 0
        assert str(g["kd_full"]) in g["sweep"] and float(g["kd_full"]) in a["grid"]
    assert r["adopted"] is None or r["adopted"] in r["ablations"]
    (diag,) = r["diagnoses"]
    assert diag["numbers"] and diag["source"]


# results/<name>.json written by each notebook, and the sanity checks of its numbers
RESULT_CHECKS = {
    "00_pullback_geometry.ipynb": ("pullback_geometry.json", check_geometry),
    "00b_identities.ipynb": ("identities.json", check_identities),
    "01_augmented_pendulum.ipynb": ("augmented_pendulum.json", check_augmented_pendulum),
    "02_learning.ipynb": ("training.json", check_training),
    "02b_orthogonality.ipynb": ("orthogonality_claims.json", check_orthogonality),
    "03_regulation.ipynb": ("regulation.json", check_regulation),
    "04_tracking.ipynb": ("tracking.json", check_tracking),
    "05_iss.ipynb": ("iss.json", check_iss),
    "06_puppet.ipynb": ("puppet.json", check_puppet),
    "07_your_own_system.ipynb": ("own_system.json", check_own_system),
}


EXTRA_RESULTS = {"06_puppet.ipynb": (("puppet_ablations.json", check_puppet_ablations),)}
"""Further results a notebook writes, and their checks."""


def test_there_are_notebooks():
    assert NOTEBOOKS, "no notebooks found under notebooks/"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_committed_clean(path):
    nb = json.loads(path.read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    with_output = [i for i, c in enumerate(code) if c.get("outputs") or c.get("execution_count") is not None]
    assert not with_output, f"{path.name}: code cells {with_output} carry outputs; strip them before committing"
    tagged = [c for c in code if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(tagged) == 1, f"{path.name}: needs exactly one code cell tagged 'parameters', found {len(tagged)}"
    assert "quick" in "".join(tagged[0]["source"]), f"{path.name}: the parameters cell must define `quick`"
    sources = "".join("".join(c["source"]) for c in code)
    assert "sys.path" not in sources, f"{path.name}: import the installed package, do not patch sys.path"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_under_papermill(path, tmp_path, monkeypatch):
    """Smoke run in quick mode; results go to a temporary folder, not the repository."""
    pm = pytest.importorskip("papermill")
    monkeypatch.setenv("ROLNN_RESULTS", str(tmp_path / "results"))
    monkeypatch.setenv("ROLNN_FIGURES", str(tmp_path / "figures"))
    out = tmp_path / path.name
    pm.execute_notebook(str(path), str(out), parameters={"quick": True}, cwd=str(path.parent),
                        progress_bar=False, kernel_name="python3")
    nb = json.loads(out.read_text())
    errors = [o for c in nb["cells"] for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    from rolnn.paths import check_provenance

    for name, check in [RESULT_CHECKS[path.name], *EXTRA_RESULTS.get(path.name, ())]:
        r = json.loads((tmp_path / "results" / "quick" / name).read_text())
        check(r)
        assert r["provenance"]["scale"] == "quick" and check_provenance(r, name) == []


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_committed_paper_scale_results_pass_the_same_checks(path):
    """The committed results/*.json (paper scale, what the book quotes) pass the checks of the smoke run."""
    from rolnn.paths import project_root

    results = project_root() / "results"
    checks = [RESULT_CHECKS[path.name], *EXTRA_RESULTS.get(path.name, ())]
    present = [(name, check) for name, check in checks if (results / name).is_file()]
    if not present:
        pytest.skip(f"no committed results of {path.name}")
    for name, check in present:
        r = json.loads((results / name).read_text())
        assert r.get("quick") is False, f"results/{name} is a quick run; commit the paper-scale one"
        check(r)
        from rolnn.paths import check_provenance

        assert check_provenance(r, f"results/{name}") == []  # computed from the models committed now


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_every_saved_figure_has_a_numbered_caption_cell(path):
    """Each figure or animation a notebook saves is shown by a cell of its own (input hidden) whose
    ``mystnb.figure`` metadata gives the book its number, name and caption; no figure is shown any other way."""
    import re

    nb = json.loads(path.read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    saved = [n for c in code for n in re.findall(r'save_(?:figure|animation)\(\w+, "([^"]+)"\)', "".join(c["source"]))]
    shown = {}
    for c in code:
        m = re.fullmatch(r'saved_(?:figure|animation)\("([^"]+)"\)', "".join(c["source"]).strip())
        if m:
            shown[m.group(1)] = c["metadata"]
    # a section the library builds saves its figures by the names it returns (save_figure(fig, name) in a loop),
    # which this static check cannot read: every figure saved by a literal name must still have its caption cell
    dynamic = any(re.search(r"save_(?:figure|animation)\(\w+, name\)", "".join(c["source"])) for c in code)
    if dynamic:
        assert set(saved) <= set(shown), f"{path.name}: saved {sorted(set(saved) - set(shown))} without a caption"
    else:
        assert set(saved) == set(shown), f"{path.name}: saved {sorted(saved)} but captioned {sorted(shown)}"
    for name, meta in shown.items():
        fig = meta.get("mystnb", {}).get("figure", {})
        assert fig.get("name") == "fig-" + name.replace("_", "-") and len(fig.get("caption", "")) > 40, name
        assert "remove-input" in meta.get("tags", []), f"{path.name}: the cell showing {name} must hide its input"
    others = [i for i, c in enumerate(code) if re.search(r"display\(fig\b|^fig$", "".join(c["source"]), re.M)]
    assert not others, f"{path.name}: code cells {others} display a figure outside its caption cell"


MAX_CODE_LINES = 120
"""The most lines of code a chapter's notebook may hold (blank lines, comments, magics and import statements not
counted): anything longer belongs in the library, where it is tested and reused."""


def _code_lines_and_definitions(path: Path) -> tuple[int, list[str]]:
    import ast

    n, defs = 0, []
    for cell in json.loads(path.read_text())["cells"]:
        if cell["cell_type"] != "code":
            continue
        lines = [ln for ln in "".join(cell["source"]).split("\n") if not ln.lstrip().startswith("%")]
        tree = ast.parse("\n".join(lines))
        imports = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                imports |= set(range(node.lineno, node.end_lineno + 1))
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda):
                defs.append(f"{type(node).__name__} at line {node.lineno}: {lines[node.lineno - 1].strip()[:60]}")
        n += sum(1 for i, ln in enumerate(lines, 1)
                 if ln.strip() and not ln.strip().startswith("#") and i not in imports)
    return n, defs


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebooks_are_thin_and_define_nothing(path):
    """Thin notebooks, fat library: at most MAX_CODE_LINES lines of code, and no function, class or lambda."""
    n, defs = _code_lines_and_definitions(path)
    assert not defs, f"{path.name} defines {defs}: move it into rolnn/"
    assert n <= MAX_CODE_LINES, f"{path.name} has {n} lines of code (> {MAX_CODE_LINES}): move the logic into rolnn/"
