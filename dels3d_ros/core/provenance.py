"""What a weights sidecar records of how it was made: the commit of the code and digests of the files it used."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path


def git_commit() -> str:
    """The checkout's HEAD commit, or "" outside a git checkout (an installed package)."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                              cwd=Path(__file__).parent).stdout.strip()
    except OSError:
        return ""


def file_digest(path: Path) -> str:
    """The file's SHA-256, its first 16 hex digits (enough to tell weights files apart)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
