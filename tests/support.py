"""Paths and small helpers shared by the tests (fixtures are in conftest.py)."""

from __future__ import annotations

import socket
from pathlib import Path

#: The repository root.
ROOT = Path(__file__).resolve().parents[1]
#: Small data shipped with the tests.
DATA = ROOT / "tests" / "data"
#: Third-party reference data beside the repository (absent in a user's clone).
SHARED_DATA = ROOT.parent / "shared" / "data"


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
