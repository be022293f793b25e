"""Model-building choices made once per model and stored with it: the settings a chapter chooses on validation data
(the puppet's gain scale from a validation sweep, the checks along a training run's snapshots) are expensive to
recompute and depend only on the model, the settings and the code that computes them. :func:`stored_choice` runs
such a step once, keyed by a content hash of all three, and stores the result in ``data/choices/<name>.json``
(committed, its sha256 in ``data/choices/MANIFEST.json`` like the weights); a later call with the same key reads it
back. ``ROLNN_REVALIDATE=1`` (``make revalidate``) recomputes every stored choice a run meets and reports the ones
that changed; a changed model, setting or code simply misses the store and recomputes.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from rolnn.core.checkpoints import record_in_manifest, verify_checkpoint


def choices_dir() -> Path:
    """``$ROLNN_CHOICES`` or ``<root>/data/choices`` (committed)."""
    from rolnn.paths import project_root

    return Path(os.environ.get("ROLNN_CHOICES", project_root() / "data" / "choices"))


def model_fingerprint(model: Any) -> str:
    """sha256 (16 hex digits) of a torch module's parameters and buffers, name by name, rounded to float32: the same
    weights give the same fingerprint whichever file or process they came from. Rounded, because
    ``ROLNN.load`` re-projects the encoder weights onto the biorthogonal manifold in float64, and that linear algebra
    rounds differently with the number of BLAS threads (a chapter and a fresh process gave two fingerprints of one
    file, December 2026); the round-off is ~1e-16, far below float32's 6e-8. (A float32 load re-projects in
    float32: another model, another fingerprint.)"""
    import torch

    h = hashlib.sha256()
    for name, t in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().to(torch.float32).cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def array_fingerprint(a: np.ndarray) -> str:
    """sha256 (16 hex digits) of an array's shape and values rounded to float32: data regenerated on another machine
    or with other threads (round-off ~1e-16) keys the same choices (the puppet's training data, regenerated in a
    fresh checkout, missed its stored choices with the float64 bytes, December 2026)."""
    a = np.ascontiguousarray(np.asarray(a, dtype=np.float64).astype(np.float32))
    return hashlib.sha256(repr(a.shape).encode() + a.tobytes()).hexdigest()[:16]


def code_fingerprint(*objects: Any) -> str:
    """sha256 (16 hex digits) of the source of modules, classes or functions: a stored choice made by other code
    is not reused."""
    h = hashlib.sha256()
    for obj in objects:
        h.update(inspect.getsource(obj).encode())
    return h.hexdigest()[:16]


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer, int)) and not isinstance(x, bool):
        return int(x)
    if x is None or isinstance(x, (str, bool)):
        return x
    raise TypeError(f"a stored choice must be JSON data (dicts, lists, numbers, strings); got {type(x).__name__}")


def key_hash(key: dict) -> str:
    """The store's key: sha256 (16 hex digits) of the canonical JSON of ``key``."""
    return hashlib.sha256(json.dumps(_jsonable(key), sort_keys=True).encode()).hexdigest()[:16]


def stored_choice(name: str, key: dict, compute: Callable[[], Any], encode: Callable[[Any], Any] = lambda v: v,
                  decode: Callable[[Any], Any] = lambda v: v, folder: Path | None = None) -> Any:
    """``compute()`` once per ``key`` (a dict of fingerprints and settings), stored in ``<folder>/<name>.json``
    (default :func:`choices_dir`); later calls with an equal key return the stored value (``decode`` of the JSON,
    ``encode`` makes the value JSON data). With ``ROLNN_REVALIDATE=1`` the value is recomputed and the store
    updated; a value that differs from the stored one is reported on stdout. A store edited by hand (its sha256 no
    longer the manifest's) is refused with what to do."""
    import fcntl

    folder = Path(folder) if folder is not None else choices_dir()
    path = folder / f"{name}.json"
    manifest = folder / "MANIFEST.json"
    h = key_hash(key)

    def read() -> dict:
        if not path.is_file():
            return {}
        try:
            verify_checkpoint(path, manifest)
        except ValueError as err:
            raise ValueError(f"stored choices {path} fail their manifest ({err}); restore them from git, or delete "
                             "the file to recompute them (make revalidate)") from err
        return json.loads(path.read_text())

    revalidate = os.environ.get("ROLNN_REVALIDATE", "") not in ("", "0")
    entries = read()
    if h in entries and not revalidate:
        return decode(entries[h]["value"])
    data = _jsonable(encode(compute()))
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f"{name}.json.lock", "w") as lock:  # another process may store another key meanwhile
        fcntl.flock(lock, fcntl.LOCK_EX)
        entries = read()
        if h in entries and entries[h]["value"] != data:
            print(f"stored choice {name} [{h}] changed on revalidation: {json.dumps(entries[h]['value'])[:200]} -> "
                  f"{json.dumps(data)[:200]}")
        entries[h] = {"key": _jsonable(key), "value": data}
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(entries, indent=1, sort_keys=True) + "\n")
        os.replace(tmp, path)
        record_in_manifest(path, manifest)
    return decode(data)
