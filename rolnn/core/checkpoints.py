"""Where checkpoints live and how they are trusted: the sha256 manifest (``MANIFEST.json``) that every save records
and every load verifies, and the committed snapshots of a run (names, epochs, the best available).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from rolnn.paths import project_root


def sha256_file(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def manifest_path(path: Path, manifest: str | Path | None, must_exist: bool = True) -> Path:
    """The manifest given, else the nearest MANIFEST.json in the file's folder or a folder above it (e.g.
    data/checkpoints/MANIFEST.json for data/checkpoints/<run>/x.pt); without one, the folder's (new) manifest,
    or, with ``must_exist``, an error that says where it was looked for."""
    if manifest is not None:
        return Path(manifest)
    folder = Path(path).resolve().parent
    for candidate in (folder, *folder.parents):
        if (candidate / "MANIFEST.json").is_file():
            return candidate / "MANIFEST.json"
    if must_exist:
        raise ValueError(f"no MANIFEST.json in {folder} or a folder above it to verify {Path(path).name} against; "
                         "restore data/checkpoints/MANIFEST.json from git, or pass the manifest the file was "
                         "recorded in (manifest=...)")
    return folder / "MANIFEST.json"


def relative_to_manifest(path: Path, mpath: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(Path(mpath).parent.resolve()))
    except ValueError:
        raise ValueError(f"{path} is not inside the folder of the manifest {mpath}: a manifest lists the files of its "
                         "own folder tree; save beside it or pass another manifest") from None


def read_manifest(mpath: Path) -> dict[str, str]:
    """The entries of a manifest, with a clear error for an unreadable one."""
    try:
        entries = json.loads(Path(mpath).read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"manifest {mpath} is unreadable or not valid JSON ({exc}); restore it with "
                         f"`git checkout -- {mpath}`") from exc
    if not isinstance(entries, dict) or not all(isinstance(v, str) for v in entries.values()):
        raise ValueError(f"manifest {mpath} is not a mapping from file to sha256; restore it from git")
    return entries


def record_in_manifest(path: Path, manifest: str | Path | None = None) -> None:
    """Add or update the sha256 of ``path`` in the manifest (under a file lock: runs may share a manifest)."""
    import fcntl
    import os

    mpath = manifest_path(path, manifest, must_exist=False)
    rel = relative_to_manifest(path, mpath)
    mpath.parent.mkdir(parents=True, exist_ok=True)
    with open(mpath.with_name(mpath.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        entries = read_manifest(mpath) if mpath.is_file() else {}
        entries[rel] = sha256_file(path)
        tmp = mpath.with_name(mpath.name + ".tmp")
        tmp.write_text(json.dumps(dict(sorted(entries.items())), indent=2) + "\n")
        os.replace(tmp, mpath)


def verify_checkpoint(path: Path, manifest: str | Path | None = None) -> None:
    """Raise ValueError unless the file's sha256 matches its manifest entry (weights, config or training state)."""
    mpath = manifest_path(path, manifest)
    if not mpath.is_file():
        raise ValueError(f"no manifest {mpath} to verify {Path(path).name} against; restore it from git or pass the "
                         "manifest the file was recorded in")
    entries = read_manifest(mpath)
    rel = relative_to_manifest(path, mpath)
    if rel not in entries:
        raise ValueError(f"{rel} is not listed in {mpath}: it was not written by rolnn (ROLNN.save or training) or the "
                         "manifest is stale; restore both from git, or retrain")
    actual = sha256_file(path)
    if actual != entries[rel]:
        raise ValueError(f"{path} is corrupted or was modified: sha256 {actual[:12]}... does not match "
                         f"{entries[rel][:12]}... in {mpath.name}; restore it with `git checkout -- {path}` "
                         "or retrain")


def checkpoint_dir() -> Path:
    return project_root() / "data" / "checkpoints"


def available_snapshots(name: str = "pendulum") -> list[str]:
    """Committed model snapshots of a run, e.g. ["epoch_0000", "epoch_0010", ..., "latest", "final"]."""
    folder = checkpoint_dir() / name
    return sorted(p.stem for p in folder.glob("*.pt") if p.stem != "checkpoint")


def snapshot_epoch(name: str, snapshot: str) -> int:
    """The training epoch of a committed snapshot (from its JSON, or its file name epoch_XXXX)."""
    info = json.loads((checkpoint_dir() / name / f"{snapshot}.json").read_text())
    if "epoch" in info:
        return int(info["epoch"])
    if snapshot.startswith("epoch_"):
        return int(snapshot.split("_")[1])
    raise ValueError(f"snapshot {snapshot} of {name} records no epoch")


def best_snapshot(name: str = "pendulum") -> tuple[str, int]:
    """("final", epochs) when the run has finished, else ("latest", the epoch it reached)."""
    snap = "final" if "final" in available_snapshots(name) else "latest"
    return snap, snapshot_epoch(name, snap)
