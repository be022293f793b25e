"""Issue: nothing lost, nothing stale. A checkpoint commit killed at any point (a deterministic hook,
``ROLNN_TEST_KILL_AT``, in a real child process) leaves a run that resumes; one writer per run folder; a fresh run
moves the old one aside."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rolnn.core.checkpoints import JOURNAL, FolderLock, best_snapshot, commit_files, recover_commit, verify_checkpoint

TRAIN = textwrap.dedent("""
    import sys
    import torch
    from rolnn.core.training import TrainSettings, Windows, train
    torch.manual_seed(0)
    out, epochs = sys.argv[1], int(sys.argv[2])
    h = 3
    q = torch.randn(16, h + 1, 15) * 0.1
    w = Windows(q, torch.zeros_like(q), torch.zeros(16, h, 15))
    s = TrainSettings(n_windows=16, horizon=h, epochs=epochs, batch_size=16, snapshots=(), checkpoint_every=1)
    train(w, out, s, resume=True, progress=False, manifest=out + "/MANIFEST.json")
    print("done")
""")


def _train(out: Path, epochs: int, kill_at: str | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("ROLNN_TEST_KILL_AT", None)
    if kill_at:
        env["ROLNN_TEST_KILL_AT"] = kill_at
    return subprocess.run([sys.executable, "-c", TRAIN, str(out), str(epochs)], env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.slow
@pytest.mark.parametrize("point", ["commit:journal", "commit:renamed-first", "commit:renamed"])
def test_a_run_killed_inside_a_checkpoint_commit_resumes(tmp_path, point):
    out = tmp_path / "run"
    first = _train(out, 1)
    assert first.returncode == 0, first.stderr
    killed = _train(out, 2, kill_at=point)  # dies while committing epoch 2
    assert killed.returncode == 137 and (out / JOURNAL).is_file()
    resumed = _train(out, 3)
    assert resumed.returncode == 0, resumed.stderr  # before the fix: "checkpoint.pt is corrupted or was modified"
    log = json.loads((out / "log.json").read_text())["epochs"]
    assert [e["epoch"] for e in log] == [0, 1, 2, 3] and not (out / JOURNAL).exists()
    for name in ("checkpoint.pt", "log.json", "latest.pt", "latest.json"):
        verify_checkpoint(out / name, out / "MANIFEST.json")


def test_staged_files_without_a_journal_are_dropped_and_a_journal_is_completed(tmp_path):
    (tmp_path / "a.txt").write_text("old")
    (tmp_path / "MANIFEST.json").write_text("{}")
    (tmp_path / "a.txt.staged").write_text("half")  # a kill before the commit began: the old state stands
    assert not recover_commit(tmp_path, tmp_path / "MANIFEST.json")
    assert not (tmp_path / "a.txt.staged").exists() and (tmp_path / "a.txt").read_text() == "old"
    (tmp_path / "a.txt.staged").write_text("new")
    commit_files({tmp_path / "a.txt": tmp_path / "a.txt.staged"}, tmp_path / "MANIFEST.json")
    verify_checkpoint(tmp_path / "a.txt", tmp_path / "MANIFEST.json")
    (tmp_path / JOURNAL).write_text(json.dumps({"a.txt": {"staged": "a.txt.staged", "sha256": "0" * 64}}))
    with pytest.raises(ValueError, match="cannot be completed.*--fresh"):
        recover_commit(tmp_path, tmp_path / "MANIFEST.json")


def test_a_second_writer_of_a_run_folder_is_refused_at_once(tmp_path):
    hold = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from rolnn.core.checkpoints import FolderLock
        with FolderLock({str(tmp_path)!r}):
            print("locked", flush=True)
            time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert hold.stdout.readline().strip() == "locked"
        with pytest.raises(RuntimeError, match=rf"another training \(pid {hold.pid}\) is writing to"):
            FolderLock(tmp_path).__enter__()
    finally:
        hold.kill()
        hold.wait()
        hold.stdout.close()
    with FolderLock(tmp_path):  # the killed holder left no stale lock
        pass


def test_a_fresh_run_moves_the_old_one_aside(tmp_path, monkeypatch):
    import torch

    from rolnn.core.training import TrainSettings, Windows, train

    monkeypatch.setattr("rolnn.core.checkpoints.checkpoint_dir", lambda: tmp_path)
    out, h = tmp_path / "pendulum", 3
    q = torch.randn(16, h + 1, 15) * 0.1
    w = Windows(q, torch.zeros_like(q), torch.zeros(16, h, 15))
    s = TrainSettings(n_windows=16, horizon=h, epochs=2, batch_size=16, snapshots=(0, 2), checkpoint_every=1)
    train(w, out, s, resume=False, progress=False, manifest=tmp_path / "MANIFEST.json")
    assert best_snapshot("pendulum") == ("final", 2)
    train(w, out, TrainSettings(**{**s.to_dict(), "epochs": 4}), resume=False, progress=False,
          manifest=tmp_path / "MANIFEST.json", max_seconds=0.0)  # a fresh run stopped at once
    assert best_snapshot("pendulum")[0] == "latest"  # before the fix: the old run's final (epoch 2)
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("pendulum.replaced-")]
    assert len(aside) == 1 and (aside[0] / "final.pt").is_file()
    entries = json.loads((tmp_path / "MANIFEST.json").read_text())
    assert not any("final" in k for k in entries)  # nothing of the old run still verifies as this folder's
