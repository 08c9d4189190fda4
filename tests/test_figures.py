"""The one way figures are made and written (dualarm._figures)."""

from __future__ import annotations

import os
import struct
import subprocess
import sys

import pytest

pytest.importorskip("matplotlib")


def _zlib_level(path) -> int:
    """FLEVEL of the first IDAT chunk's zlib header (0: fastest .. 3: maximum)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    p = 8
    while p < len(data):
        (n,) = struct.unpack(">I", data[p:p + 4])
        kind = data[p + 4:p + 8]
        if kind == b"IDAT":
            cmf, flg = data[p + 8], data[p + 9]
            assert cmf & 0x0F == 8 and (cmf * 256 + flg) % 31 == 0  # deflate, valid header
            return flg >> 6
        p += 12 + n
    raise AssertionError("no IDAT chunk")


def test_save_png_writes_the_fastest_zlib_level(tmp_path):
    from dualarm._figures import new_figure, save_png

    fig = new_figure(figsize=(3, 2), dpi=50)
    fig.add_subplot().plot([0, 1], [1, 0])
    path = save_png(fig, tmp_path / "a.png")
    assert path == tmp_path / "a.png"
    assert _zlib_level(path) == 0
    save_png(fig, tmp_path / "b.png", dpi=80)
    assert _size(tmp_path / "a.png") == (150, 100)   # the figure's own dpi
    assert _size(tmp_path / "b.png") == (240, 160)


def test_a_figure_that_cannot_be_written_leaves_no_file(tmp_path, monkeypatch):
    """A full disk while writing a figure: no empty or partial PNG is left (a rerun would
    refuse it as existing), and the command says so in one line with exit status 2."""
    import errno

    from matplotlib.figure import Figure

    from dualarm._figures import new_figure, save_png
    from dualarm.cli import main

    real = Figure.savefig

    def full(self, fname, *a, **k):
        real(self, fname, *a, **k)          # the bytes land, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device", str(fname))

    monkeypatch.setattr(Figure, "savefig", full)
    fig = new_figure(figsize=(3, 2), dpi=50)
    with pytest.raises(OSError):
        save_png(fig, tmp_path / "a.png")
    assert list(tmp_path.iterdir()) == []
    import numpy as np

    from dualarm.geometry.presets import DEFAULT_PRESET, preset
    from dualarm.logs import write_log
    from tests.logs.test_logs import random_log

    log = tmp_path / "in" / "log.csv"
    log.parent.mkdir()
    write_log(log, random_log(np.random.default_rng(1), 50),
              system=preset(DEFAULT_PRESET).system)
    out = tmp_path / "plot"
    code = main(["plot", str(log), "--out", str(out)])
    assert code == 2
    assert not out.exists() or not any(out.iterdir())   # no figure, no partial file


def _size(path) -> tuple[int, int]:
    """(width, height) of a PNG, from its IHDR chunk."""
    return struct.unpack(">II", path.read_bytes()[16:24])


def test_the_figures_neither_import_pyplot_nor_switch_the_backend(tmp_path):
    code = f"""
import sys, matplotlib
before = matplotlib.get_backend()
from dualarm.sim.campaign import write_campaign_figure
from dualarm.plots import write_figures
from dualarm.logs import read_log
rows = [dict(policy=p, motion="I", force_limit_N=f, approach="slow", min_clearance_m=0.1,
             peak_force_N=f, contact=False) for p in ("paper", "ramp") for f in (50.0, 150.0)]
write_campaign_figure(rows, {str(tmp_path / "campaign.png")!r})
write_figures(read_log({str(_small_log())!r}), {str(tmp_path)!r})
assert "matplotlib.pyplot" not in sys.modules, "pyplot imported"
assert matplotlib.get_backend() == before, (before, matplotlib.get_backend())
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={**os.environ, "MPLBACKEND": "svg"}, timeout=120)
    assert r.returncode == 0, r.stderr
    for name in ("campaign.png", "model3d.png", "distance.png", "force.png"):
        assert _zlib_level(tmp_path / name) == 0


def _small_log():
    from pathlib import Path

    return Path(__file__).parent / "data" / "replay_small.csv"


def test_ticks_at_whole_numbers_and_at_most_n():
    from dualarm._figures import new_figure, ticks

    ax = new_figure().add_subplot()
    ax.set_ylim(0, 2.2)
    ax.yaxis.set_major_locator(ticks(integer=True))
    values = [v for v in ax.get_yticks() if 0 <= v <= 2.2]
    assert values == [0.0, 1.0, 2.0]
    ax.set_xlim(-0.7, 0.7)
    ax.xaxis.set_major_locator(ticks(most=4))
    assert len([v for v in ax.get_xticks() if -0.7 <= v <= 0.7]) <= 5


def test_a_report_that_cannot_be_written_leaves_no_file(tmp_path, monkeypatch):
    """validate.md, sessions.md, fleet.md, campaign.md go through one writer: a full disk
    leaves neither the report nor its temporary file."""
    import errno
    from pathlib import Path

    from dualarm._files import write_text

    real = Path.write_text

    def full(self, data, *a, **k):
        real(self, data[: len(data) // 2], *a, **k)
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_text", full)
    with pytest.raises(OSError):
        write_text(tmp_path / "validate.md", "x" * 1000)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(Path, "write_text", real)
    assert write_text(tmp_path / "validate.md", "ok\n").read_text() == "ok\n"
