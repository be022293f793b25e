"""Check that the staged (git index) data/checkpoints/MANIFEST.json matches the staged checkpoint files, so that a
commit made while a training rewrites its files is consistent. Exit 1 on a mismatch; run before `git commit`
(``--rev HEAD`` checks a commit instead)."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

REV = ""


def staged(path: str) -> bytes:
    return subprocess.run(["git", "show", f"{REV}:{path}"], check=True, capture_output=True).stdout


def main() -> int:
    global REV
    if len(sys.argv) == 3 and sys.argv[1] == "--rev":
        REV = sys.argv[2]
    manifest = json.loads(staged("data/checkpoints/MANIFEST.json"))
    bad = []
    for rel, digest in manifest.items():
        try:
            blob = staged(f"data/checkpoints/{rel}")
        except subprocess.CalledProcessError:
            bad.append(f"{rel}: listed in the manifest but not staged")
            continue
        if hashlib.sha256(blob).hexdigest() != digest:
            bad.append(f"{rel}: staged file does not match its manifest sha256")
    for line in bad:
        print(line)
    print(f"{len(manifest)} manifest entries, {len(bad)} problems")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
