"""Notebooks: committed clean (no outputs, one `parameters` cell) and runnable under papermill."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rolnn.chapters import all_chapters

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("[0-9]*.ipynb"))


























# results/<name>.json written by each notebook, and the sanity checks of its numbers: the book's chapter registry
# (rolnn.chapters: each chapter registers them from its system's folder)
CHAPTERS = all_chapters()
RESULT_CHECKS = {f"{stem}.ipynb": [(f"{name}.json", ch.checks[name]) for name in ch.results]
                 for stem, ch in CHAPTERS.items()}


def test_every_notebook_is_a_registered_chapter_and_in_the_book():
    """A notebook without a chapter entry (its results, checks, warm-up) or without its toc line is a chapter the
    book would miss; an entry without a notebook is stale."""
    toc = (ROOT / "book" / "_toc.yml").read_text()
    assert {p.stem for p in NOTEBOOKS} == set(CHAPTERS)
    for stem, ch in CHAPTERS.items():
        assert f"executed/{stem}" in toc, stem
        assert all(d in CHAPTERS for d in ch.depends), (stem, ch.depends)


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

    for name, check in RESULT_CHECKS[path.name]:
        r = json.loads((tmp_path / "results" / "quick" / name).read_text())
        check(r)
        assert r["provenance"]["scale"] == "quick" and check_provenance(r, name) == []


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_committed_paper_scale_results_pass_the_same_checks(path):
    """The committed results/*.json (paper scale, what the book quotes) pass the checks of the smoke run."""
    from rolnn.paths import project_root

    results = project_root() / "results"
    checks = RESULT_CHECKS[path.name]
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
