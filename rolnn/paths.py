"""Where things live: generated-data cache, results, figures. Overridable by environment variables."""

from __future__ import annotations

import os
from pathlib import Path

_PKG_ROOT = Path(__file__).resolve().parents[1]


def project_root() -> Path:
    """The repository root for an editable install (the folder holding pyproject.toml), else the cwd."""
    if (_PKG_ROOT / "pyproject.toml").is_file():
        return _PKG_ROOT
    return Path.cwd()


def cache_dir() -> Path:
    """Generated data (git-ignored): ``$ROLNN_CACHE`` or ``<root>/data/generated``."""
    path = Path(os.environ.get("ROLNN_CACHE", project_root() / "data" / "generated"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def results_dir(quick: bool = False) -> Path:
    """Key numbers of the experiments: ``$ROLNN_RESULTS`` or ``<root>/results``.

    Paper-scale runs write ``results/*.json`` (committed); quick runs write ``results/quick/*.json``
    (git-ignored), so a quick build never overwrites the paper-scale numbers.
    """
    path = Path(os.environ.get("ROLNN_RESULTS", project_root() / "results"))
    if quick:
        path = path / "quick"
    path.mkdir(parents=True, exist_ok=True)
    return path


def figures_dir() -> Path:
    """Saved figures: ``$ROLNN_FIGURES`` or ``<root>/book/figures``."""
    path = Path(os.environ.get("ROLNN_FIGURES", project_root() / "book" / "figures"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_results(name: str, data: dict, quick: bool = False) -> None:
    """Write a chapter's key numbers to ``results_dir(quick) / f"{name}.json"`` (numpy scalars as floats). Returns
    None, so that a notebook cell ending with it shows nothing."""
    import json

    (results_dir(quick) / f"{name}.json").write_text(json.dumps(data, indent=2, default=float) + "\n")
