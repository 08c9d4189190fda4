"""The documentation builds: every page, every link inside the site, and the API reference
from the docstrings (mkdocs + mkdocstrings, warnings are errors)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.support import ROOT

pytest.importorskip("mkdocs")
pytest.importorskip("mkdocstrings")


def test_docs_build_strict(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                        str(ROOT / "mkdocs.yml"), "--site-dir", str(tmp_path / "site")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    api = (tmp_path / "site" / "reference" / "api" / "index.html").read_text("utf-8")
    for name in ("DualArmSystem", "min_distance", "CollisionMonitor", "read_log", "Client"):
        assert name in api
