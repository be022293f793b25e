"""Where checkpoints live and how they are trusted: the sha256 manifest (``MANIFEST.json``) that every save records
and every load verifies, and the committed snapshots of a run (names, epochs, the best available).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import time
from pathlib import Path

from rolnn.paths import project_root, root_hint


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


def _edit_manifest(mpath: Path, edit: object) -> None:
    """Read, change (``edit(entries)`` in place) and atomically rewrite a manifest, under its file lock (runs may
    share a manifest)."""

    mpath.parent.mkdir(parents=True, exist_ok=True)
    with open(mpath.with_name(mpath.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        entries = read_manifest(mpath) if mpath.is_file() else {}
        edit(entries)
        tmp = mpath.with_name(mpath.name + ".tmp")
        tmp.write_text(json.dumps(dict(sorted(entries.items())), indent=2) + "\n")
        os.replace(tmp, mpath)


def record_in_manifest(path: Path, manifest: str | Path | None = None) -> None:
    """Add or update the sha256 of ``path`` in the manifest (under a file lock: runs may share a manifest)."""
    mpath = manifest_path(path, manifest, must_exist=False)
    rel = relative_to_manifest(path, mpath)
    _edit_manifest(mpath, lambda entries: entries.__setitem__(rel, sha256_file(path)))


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
    snaps = available_snapshots(name)
    if not snaps:
        runs = sorted(p.name for p in checkpoint_dir().glob("*") if p.is_dir() and any(p.glob("*.pt")))
        raise FileNotFoundError(f"no run {name!r} with snapshots in {checkpoint_dir()}: the committed runs are "
                                f"{runs or 'none'}; train it (python -m rolnn train) or restore data/checkpoints "
                                f"from git{root_hint()}")
    snap = "final" if "final" in snaps else "latest"
    if snap not in snaps:
        raise FileNotFoundError(f"run {name!r} has neither final.pt nor latest.pt in {checkpoint_dir() / name} "
                                f"(only {snaps[:5]}...): name a snapshot, or resume its training")
    return snap, snapshot_epoch(name, snap)


# ----------------------------------------------------------------------------- crash-safe commits, one writer
JOURNAL = "commit.journal.json"
"""The journal of a checkpoint commit in progress (in the run folder): which staged file becomes which, with its
sha256. It is written, complete, before the first file is renamed into place and removed after the last is
recorded in the manifest, so a kill at any point leaves either the previous commit (no journal) or a journal that
:func:`recover_commit` rolls forward."""


def _kill_point(name: str) -> None:
    """A deterministic crash for the tests (``ROLNN_TEST_KILL_AT=<name>``): the process dies here as a kill -9."""

    if os.environ.get("ROLNN_TEST_KILL_AT") == name:
        os._exit(137)


def commit_files(staged: dict[Path, Path], manifest: Path | None) -> None:
    """Move the staged files into place as one commit (final path -> complete staged file): journal, renames, manifest
    records, then the journal goes. A process killed anywhere in between leaves a state :func:`recover_commit`
    completes."""

    folder = next(iter(staged)).parent
    journal = folder / JOURNAL
    entries = {final.name: {"staged": tmp.name, "sha256": sha256_file(tmp)} for final, tmp in staged.items()}
    tmp_journal = folder / (JOURNAL + ".tmp")
    tmp_journal.write_text(json.dumps(entries, indent=1))
    os.replace(tmp_journal, journal)
    _kill_point("commit:journal")
    for i, (final, tmp) in enumerate(staged.items()):
        os.replace(tmp, final)
        if i == 0:
            _kill_point("commit:renamed-first")
    _kill_point("commit:renamed")
    if manifest is not None:
        for final in staged:
            record_in_manifest(final, manifest)
    journal.unlink()


def recover_commit(folder: Path, manifest: Path | None) -> bool:
    """Complete a checkpoint commit that a killed process left half done (its journal exists): rename the staged
    files still waiting, record every file of the commit in the manifest, drop the journal. Staged files without a
    journal (a kill before the commit began) are removed: the previous commit is intact. Returns whether a commit
    was completed."""

    folder = Path(folder)
    journal = folder / JOURNAL
    if not journal.is_file():
        for stray in folder.glob("*.staged"):
            stray.unlink()
        return False
    entries = json.loads(journal.read_text())
    for name, e in entries.items():
        final, tmp = folder / name, folder / e["staged"]
        if tmp.is_file():
            os.replace(tmp, final)
        if not final.is_file() or sha256_file(final) != e["sha256"]:
            raise ValueError(f"the interrupted checkpoint commit in {folder} cannot be completed: {name} is missing or "
                             f"differs from its journal ({JOURNAL}); restore the run from git or start afresh "
                             "(--fresh)")
    if manifest is not None:
        for name in entries:
            record_in_manifest(folder / name, manifest)
    journal.unlink()
    return True


class FolderLock:
    """An exclusive lock of a run folder by its one writer (``<folder>/.writer.lock``, fcntl: released by the
    operating system when the process ends, so a crash leaves no stale lock). A second writer fails at once with the
    first one's pid and what to do."""

    def __init__(self, folder: Path, what: str = "training") -> None:
        self.path = Path(folder) / ".writer.lock"
        self.what = what
        self.handle = None

    def __enter__(self) -> FolderLock:

        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = open(self.path, "a+")  # noqa: SIM115 - held until __exit__
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.seek(0)
            other = handle.read().strip() or "?"
            handle.close()
            raise RuntimeError(f"another {self.what} (pid {other}) is writing to {self.path.parent}; wait for it to "
                               "finish or stop it, or use another output folder") from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        self.handle = handle
        return self

    def __exit__(self, *exc: object) -> None:
        if self.handle is not None:
            self.handle.close()  # closing releases the lock
            self.handle = None


def remove_from_manifest(paths: list[Path], manifest: Path) -> None:
    """Drop the entries of ``paths`` from a manifest (under its lock)."""
    mpath = Path(manifest)
    if not mpath.is_file():
        return
    rels = [relative_to_manifest(p, mpath) for p in paths]

    def drop(entries: dict) -> None:
        for rel in rels:
            entries.pop(rel, None)

    _edit_manifest(mpath, drop)


def move_run_aside(folder: Path, manifest: Path | None) -> Path | None:
    """Before a fresh run in ``folder``: move what an earlier run left there to ``<folder>.replaced-<time>/`` and drop
    its manifest entries, so that nothing of it (snapshots, final model, log) can be read as the new run's. Returns
    where it went (None if the folder held no run)."""

    folder = Path(folder)
    keep = {".writer.lock"} | ({Path(manifest).name, Path(manifest).name + ".lock"} if manifest is not None and
                                Path(manifest).parent.resolve() == folder.resolve() else set())
    files = [p for p in folder.iterdir() if p.is_file() and p.name not in keep] if folder.is_dir() else []
    if not files:
        return None
    dest = folder.with_name(f"{folder.name}.replaced-{time.strftime('%Y%m%d-%H%M%S')}")
    dest.mkdir(parents=True, exist_ok=False)
    if manifest is not None:
        remove_from_manifest(files, manifest)
    for p in files:
        shutil.move(str(p), dest / p.name)
    return dest


# ----------------------------------------------------------------------------- committed copies of cached runs
PUBLISHED = "PUBLISHED.json"
"""The list of a published run's files with their sha256 (written by :func:`publish_run`, checked by
:func:`seed_run` before a single file is copied)."""


def published_runs_dir() -> Path:
    """Committed copies of cached trainings (``data/checkpoints/runs/<name>-<key>``, made by :func:`publish_run`)."""
    return checkpoint_dir() / "runs"


def publish_run(run_dir: str | Path, root: str | Path | None = None) -> Path:
    """Copy a finished run of :func:`rolnn.core.training.train_cached` (its folder ``<cache>/runs/<name>-<key>``)
    to ``root`` (default :func:`published_runs_dir`) under the same name, with ``PUBLISHED.json`` listing every
    file's sha256 (lock files left out). Committed with the code, it is what a fresh clone's ``train_cached`` of the
    same definition (the same key: data, settings and model) reads instead of training again. Returns the copy."""
    src = Path(run_dir)
    if not (src / "final.pt").is_file():
        raise ValueError(f"{src} holds no finished run (no final.pt): finish the training before publishing it")
    dst = (Path(root) if root is not None else published_runs_dir()) / src.name
    names = sorted(p.name for p in src.iterdir() if p.is_file() and not p.name.endswith(".lock"))
    digests = {name: sha256_file(src / name) for name in names}
    _copy_folder(src, names, dst, extra={PUBLISHED: json.dumps(digests, indent=2) + "\n"})
    return dst


def seed_run(run_dir: str | Path, root: str | Path | None = None) -> bool:
    """Where ``run_dir`` (a cached run's folder) does not exist and ``root`` (default :func:`published_runs_dir`)
    holds a published run of its name, check every file of it against its ``PUBLISHED.json`` and copy them into
    ``run_dir`` (via a temporary folder, renamed: a kill leaves no half copy). Returns whether it copied. A file
    that does not match fails with a message: nothing is copied from a corrupted publication."""
    target = Path(run_dir)
    src = (Path(root) if root is not None else published_runs_dir()) / target.name
    if target.exists() or not (src / PUBLISHED).is_file():
        return False
    entries = read_manifest(src / PUBLISHED)
    for name, digest in entries.items():
        path = src / name
        if not path.is_file() or sha256_file(path) != digest:
            raise ValueError(f"the published run {src} is incomplete or corrupted ({name} is missing or does not "
                             f"match {PUBLISHED}): restore it with `git checkout -- {src}`, or delete the folder "
                             "to train the run anew")
    _copy_folder(src, list(entries), target)
    return True


def _copy_folder(src: Path, names: list[str], dst: Path, extra: dict[str, str] | None = None) -> None:
    """Copy the files ``names`` of ``src`` (and write the texts ``extra``) into a temporary folder renamed to
    ``dst`` at the end (replacing it): a kill leaves no half copy."""
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in names:
        shutil.copy2(src / name, tmp / name)
    for name, text in (extra or {}).items():
        (tmp / name).write_text(text)
    if dst.exists():
        shutil.rmtree(dst)
    os.replace(tmp, dst)
