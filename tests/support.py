"""Paths and small helpers shared by the tests (fixtures are in conftest.py)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

#: The repository root.
ROOT = Path(__file__).resolve().parents[1]
#: Small data shipped with the tests.
DATA = ROOT / "tests" / "data"


def _shared_data() -> Path:
    """``../shared/data`` beside the repository; for a git worktree, beside the main
    checkout whose ``.git`` it points to; ``DUALARM_SHARED_DATA`` overrides both."""
    if os.environ.get("DUALARM_SHARED_DATA"):
        return Path(os.environ["DUALARM_SHARED_DATA"])
    here = ROOT.parent / "shared" / "data"
    git = ROOT / ".git"
    if not here.exists() and git.is_file():  # "gitdir: <main>/.git/worktrees/<name>"
        text = git.read_text(encoding="utf-8", errors="replace").strip()
        if text.startswith("gitdir:"):
            main = Path(text[len("gitdir:"):].strip()).parents[2]
            return main.parent / "shared" / "data"
    return here


#: Third-party reference data beside the repository (absent in a user's clone).
SHARED_DATA = _shared_data()


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
