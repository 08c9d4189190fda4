"""dualarm._optional: one way to import an optional dependency, one message without it."""

from __future__ import annotations

import re
import sys

import pytest

from dualarm._optional import install_hint, optional, require
from tests.support import ROOT


def test_require_names_what_needs_it_and_the_extra():
    with pytest.raises(ImportError, match=r'^a Parquet log needs dualarm_no_such_module: '
                                          r'pip install "dualarm\[logs\]"$') as info:
        require("dualarm_no_such_module.sub", extra="logs", what="a Parquet log")
    assert info.value.name == "dualarm_no_such_module"
    assert info.value.__cause__ is None and info.value.__suppress_context__
    with pytest.raises(ImportError, match=r"^the iiwa14 preset needs pybullet_data_x: "
                                          r"pip install pybullet$"):
        require("pybullet_data_x", extra=None, what="the iiwa14 preset",
                install="pip install pybullet")
    with pytest.raises(ImportError, match=r"^figures need matplotlib: "):
        require("dualarm_no_such_module", extra="plot", what="figures", package="matplotlib",
                plural=True)


def test_require_and_optional_return_the_module():
    assert require("json", extra="logs", what="x") is sys.modules["json"]
    assert optional("json") is sys.modules["json"]
    assert optional("dualarm_no_such_module") is None
    assert install_hint("ros") == 'pip install "dualarm[ros]"'


def test_a_blocked_module_is_missing(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(ImportError, match=r'pip install "dualarm\[plot\]"'):
        require("matplotlib.figure", extra="plot", what="figures")
    assert optional("matplotlib.figure") is None


def test_no_other_install_message_is_written_by_hand():
    """Every ImportError that tells what to install comes from dualarm._optional."""
    pattern = re.compile(r"ImportError\([^)]*pip install", re.S)
    found = [str(p.relative_to(ROOT)) for p in (ROOT / "src" / "dualarm").rglob("*.py")
             if p.name != "_optional.py" and pattern.search(p.read_text(encoding="utf-8"))]
    assert found == []
