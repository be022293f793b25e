"""Where things live: generated-data cache, results, figures. Overridable by environment variables."""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

CACHE_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error, json.JSONDecodeError)
"""What reading a damaged cache file can raise (a bit flip in a compressed array raises zlib.error)."""

_PKG_ROOT = Path(__file__).resolve().parents[1]


def project_root() -> Path:
    """The repository root for an editable install (the folder holding pyproject.toml), else the cwd."""
    if (_PKG_ROOT / "pyproject.toml").is_file():
        return _PKG_ROOT
    return Path.cwd()


def root_hint() -> str:
    """Why an artefact of the repository may be missing where :func:`project_root` looks: for an install that is
    not editable the root is the current folder, which may not be the repository."""
    if (_PKG_ROOT / "pyproject.toml").is_file():
        return ""
    return (f" (rolnn is installed from {_PKG_ROOT}, not as an editable install of the repository, so the repository "
            f"is looked for in the current folder, {Path.cwd()}: run from the repository root or install it with "
            "`pip install -e .`)")


def env_dir(var: str, default: Path) -> Path:
    """The folder ``$var`` names (an empty value counts as unset: ``default``), created; a clear error where it is
    a file."""
    raw = os.environ.get(var, "")
    path = Path(raw) if raw.strip() else default
    return ensure_folder(path, f"${var} ({path})" if raw.strip() else "")


def file_in_the_way(path: Path) -> Path | None:
    """The file (``path`` itself or a parent) that keeps ``path`` from being a folder; None where there is none."""
    return next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), None)


def ensure_folder(path: Path, named: str = "") -> Path:
    """``path`` created as a folder; a clear error where it (or a parent) is a file. ``named``: how the error
    names it (e.g. the option or variable that gave it)."""
    bad = file_in_the_way(path)
    if bad is not None:
        raise NotADirectoryError(f"{named or path}: {bad} is a file, not a folder; point it at a folder")
    path.mkdir(parents=True, exist_ok=True)
    return path


def read_json(path: Path, what: str = "") -> dict:
    """A JSON file of the project, with an error that names it and what to do where it is truncated or damaged."""
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON ({err}): it was truncated or edited; restore it "
                         f"(git checkout -- {path}) or {what or 'rerun what writes it'}") from None


@contextmanager
def cache_entry_lock(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on the cache entry ``path`` (``<path>.lock``, fcntl): a second process asking for the
    same entry waits until the first has written it, then reads it instead of building it again. The kernel
    releases the lock when its process ends, so a crashed writer leaves no stale lock."""
    import fcntl

    for p in (path, path.with_suffix(".json")):
        if p.is_dir():  # before minutes of simulation whose save would then fail
            raise IsADirectoryError(f"the cache entry {p} is a folder, not a file: move it away (the cache holds "
                                    "generated data only) and rerun")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        yield


def save_npz_atomically(path: Path, meta: dict, **arrays: object) -> None:
    """Write a cache entry (``path``, compressed arrays, and its ``.json`` metadata) under temporary names of this
    process, then rename: a partial file never carries the final name, and two writers never share a file."""
    import numpy as np

    path.parent.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}.tmp"
    tmp = path.with_name(f"{path.stem}.{tag}.npz")
    tmp_meta = path.with_name(f"{path.stem}.{tag}.json")
    np.savez_compressed(tmp, **arrays)
    tmp_meta.write_text(json.dumps(meta, indent=2, default=list))
    os.replace(tmp_meta, path.with_suffix(".json"))
    os.replace(tmp, path)


def cache_dir() -> Path:
    """Generated data (git-ignored): ``$ROLNN_CACHE`` or ``<root>/data/generated``."""
    return env_dir("ROLNN_CACHE", project_root() / "data" / "generated")


def results_dir(quick: bool = False) -> Path:
    """Key numbers of the experiments: ``$ROLNN_RESULTS`` or ``<root>/results``.

    Paper-scale runs write ``results/*.json`` (committed); quick runs write ``results/quick/*.json``
    (git-ignored), so a quick build never overwrites the paper-scale numbers.
    """
    path = env_dir("ROLNN_RESULTS", project_root() / "results")
    return ensure_folder(path / "quick") if quick else path


def figures_dir() -> Path:
    """Saved figures: ``$ROLNN_FIGURES`` or ``<root>/book/figures``."""
    return env_dir("ROLNN_FIGURES", project_root() / "book" / "figures")


def variant_results_dir(quick: bool = False, variant: str = "paper") -> Path:
    """Where the results of a pendulum ``variant`` live: ``results_dir(quick)`` for ``paper`` (and systems without
    variants), its subfolder ``<variant>/`` for the others (e.g. ``results/coupled/``, the stress test)."""
    path = _variant_folder(results_dir(quick), variant)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _variant_folder(base: Path, variant: str) -> Path:
    """``base`` for the ``paper`` variant, ``base / variant`` for the others."""
    if not (isinstance(variant, str) and variant.isidentifier()):
        raise ValueError(f"variant must be a plain name such as 'paper' or 'coupled', got {variant!r}")
    return base if variant == "paper" else base / variant


def write_results(name: str, data: dict, scale: object) -> None:
    """Write a chapter's key numbers to ``f"{name}.json"`` in ``variant_results_dir(scale.quick, data["variant"])``
    (numpy scalars as floats; no ``variant`` key: the paper variant's folder). ``scale``: the chapter's
    :class:`rolnn.systems.base.Scale` (a bare bool ``quick`` is accepted for the chapters without a system).
    Returns None, so that a notebook cell ending with it shows nothing.

    The file records its ``provenance``: the scale, and the sha256 of every checkpoint the process loaded
    (``rolnn.core.model.loaded_models``), which the book build checks against the committed files
    (:func:`check_provenance`)."""
    from rolnn.core.model import loaded_models

    quick = scale if isinstance(scale, bool) else getattr(scale, "quick", None)
    if not isinstance(quick, bool):
        raise TypeError(f"write_results needs the chapter's Scale (or a bool quick), got {type(scale).__name__}")
    path = variant_results_dir(quick, data.get("variant", "paper")) / f"{name}.json"
    data = {**data, "provenance": {"scale": "quick" if quick else "paper", "models": loaded_models()}}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float) + "\n")
    os.replace(tmp, path)


def check_provenance(data: dict, source: str) -> list[str]:
    """The models a results file ``data`` (read from ``source``) was computed from whose weights file is missing or
    no longer the one it recorded (``provenance.models``: path -> sha256), as messages that say what to rerun; []
    where all match. A file without provenance (written before it was recorded) gives one message too."""
    from rolnn.core.checkpoints import sha256_file

    prov = data.get("provenance")
    if not isinstance(prov, dict) or not isinstance(prov.get("models"), dict):
        return [f"{source} records no provenance (the models it was computed from): rerun its chapter"]
    out = []
    for rel, sha in prov["models"].items():
        p = Path(rel) if Path(rel).is_absolute() else project_root() / rel
        if not p.is_file():
            out.append(f"{source} was computed from {rel}, which no longer exists: rerun its chapter")
        elif sha256_file(p) != sha:
            out.append(f"{source} was computed from {rel} with sha256 {sha[:12]}, but that file has changed since "
                       "(retrained or restored): rerun its chapter")
    return out


def read_results(name: str, variant: str = "paper") -> dict:
    """The committed paper-scale key numbers of a chapter (``<root>/results/[<variant>/]<name>.json``, whatever
    ``$ROLNN_RESULTS`` says: they are artefacts of the repository, like the checkpoints), for the chapters that
    quote another's results (the stress tests, the orthogonality chapter); a clear error if they are missing."""
    path = _variant_folder(project_root() / "results", variant) / f"{name}.json"
    if not path.is_file():
        hint = {"coupled": "make coupled", "paper": "make book"}.get(variant, "the chapter")
        if name == "orthogonality":
            hint = "make sweep"
        raise FileNotFoundError(f"{path} is missing: run {hint} first (variant {variant!r}){root_hint()}")
    return read_json(path, f"rerun {name}'s chapter")
