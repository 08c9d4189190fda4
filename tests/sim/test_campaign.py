"""dualarm campaign: the grid, the rows, the files, the CLI (the quick subset)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

mujoco = pytest.importorskip("mujoco")

from dualarm.monitor import POLICIES  # noqa: E402
from dualarm.sim.campaign import (  # noqa: E402
    CAMPAIGN_COLUMNS,
    GRID,
    QUICK_GRID,
    Grid,
    RunSpec,
    format_campaign,
    run_campaign,
    withstands,
)


def test_grid_is_motions_forces_approaches_and_policies():
    assert GRID.motions == ("I", "II", "III")
    assert GRID.forces == (32.0, 60.0, 150.0, 300.0)
    assert GRID.approaches == ("nominal", "fast")
    assert set(GRID.policies) - {"none"} <= set(POLICIES)
    assert len(GRID.specs()) == 3 * 4 * 2 * 7
    # each run is the motion's whole cycle: rest, approach, hold, the way back, rest
    from dualarm.sim.campaign import APPROACH_TIMES
    from dualarm.sim.motions import get_motion

    for m in GRID.motions:
        for a, t_in in APPROACH_TIMES.items():
            mo = get_motion(m).variant(approach_time=t_in)
            assert RunSpec(m, "paper", 32.0, a).duration == pytest.approx(mo.duration)
    assert RunSpec("I", "paper", 32.0, "nominal").duration == pytest.approx(13.5)
    assert RunSpec("I", "paper", 32.0, "fast").duration == pytest.approx(8.6)


def test_quick_campaign_writes_rows_and_refuses_to_overwrite(tmp_path):
    rows = run_campaign(tmp_path, QUICK_GRID, jobs=1, progress=False, figure=False,
                        preset="paper", geometry="capsules")
    with open(tmp_path / "campaign.csv") as fh:
        back = list(csv.DictReader(fh))
    assert tuple(back[0]) == CAMPAIGN_COLUMNS
    assert [r["policy"] for r in back] == ["none", "paper", "combined"]
    by = {r["policy"]: r for r in rows}
    # without the monitor a 150 N fast push makes the capsules touch; the contact and the
    # true clearance agree (the clearance is over all 16 capsule pairs)
    assert by["none"]["contact"] and by["none"]["min_clearance_m"] < 0.0
    for r in rows:
        assert r["contact"] == (r["min_clearance_m"] < 0.0)
        assert 0.0 < r["peak_force_N"] <= 150.0 + 1e-9
        assert r["min_clearance_m"] <= r["dc_min_m"] + 1e-9  # all pairs <= monitored pairs
    assert by["combined"]["repulsion_max_N"] > 0 and by["paper"]["repulsion_max_N"] == 0
    assert by["combined"]["threshold_max_m"] > by["paper"]["threshold_max_m"]
    md = (tmp_path / "campaign.md").read_text()
    assert "| none | **TOUCH** /" in md
    assert {r["geometry"] for r in back} == {"capsules"} and back[0]["preset"] == "paper"
    assert "system: preset paper; contact geometry: capsules" in md
    with pytest.raises(FileExistsError, match="nothing is overwritten"):
        run_campaign(tmp_path, QUICK_GRID, jobs=1, progress=False, figure=False,
                     preset="paper", geometry="capsules")
    with pytest.raises(ValueError, match="`tester`"):  # overwrite=True: past the check
        run_campaign(tmp_path, QUICK_GRID, jobs=1, progress=False, figure=False,
                     preset="paper", geometry="capsules", tester="robot", overwrite=True)


def test_format_and_withstands_on_synthetic_rows():
    rows = [dict(motion="I", policy=p, force_limit_N=f, approach="nominal",
                 geometry="capsules", min_clearance_m=c, contact=c < 0, peak_force_N=f)
            for p, f, c in (("a", 32.0, 0.1), ("a", 150.0, -0.001), ("b", 32.0, 0.2),
                            ("b", 150.0, 0.05))]
    w = withstands(rows)
    assert w == {"a": ["I/32 N/nominal"], "b": ["I/32 N/nominal", "I/150 N/nominal"]}
    md = format_campaign(rows)
    assert "| a | 0.100 / 32 | **TOUCH** / 150 |" in md
    assert "- **a**: 1 of 2; touches in I/150 N/nominal\n" in md
    assert "- **b**: 2 of 2\n" in md
    rows.append(dict(rows[1], force_limit_N=300.0, peak_force_N=300.0))  # a: 1 of 3
    assert "- **a**: 1 of 3: I/32 N/nominal\n" in format_campaign(rows)
    assert not math.isnan(Grid(("I",), (1.0,), ("fast",), ("paper",)).specs()[0].duration)


def test_cli_campaign_errors(tmp_path, capsys):
    from dualarm.cli import main

    (tmp_path / "campaign.csv").write_text("x\n")
    assert main(["campaign", "--quick", "--out", str(tmp_path), "--quiet"]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["campaign", "--quick", "--out", str(tmp_path / "n"), "--jobs", "0"]) == 2
    assert "--jobs must be >= 1" in capsys.readouterr().err


def test_cli_campaign_subset_errors(tmp_path, capsys):
    from dualarm.cli import main

    out = str(tmp_path / "x")
    assert main(["campaign", "--out", out, "--motions", "IV", "--quiet"]) == 2
    assert "--motions: unknown ['IV']" in capsys.readouterr().err
    assert main(["campaign", "--out", out, "--forces", "lots", "--quiet"]) == 2
    assert "--forces: expected numbers" in capsys.readouterr().err
    assert main(["campaign", "--out", out, "--approaches", "slow", "--quiet"]) == 2
    assert "--approaches: unknown ['slow']" in capsys.readouterr().err


def test_scripted_tester_column_and_fixed_base_pair_left_out():
    from dualarm.sim.campaign import MOVING_PAIRS, run_one

    assert len(MOVING_PAIRS) == 15 and (0, 0) not in MOVING_PAIRS
    r = run_one(RunSpec("III", "paper", 60.0, "fast", tester="scripted"))
    assert r["tester"] == "scripted" and r["reactions"] == 0
    # with AB-A'B' in, every run would read its constant 0.096 m; this one stays farther
    assert 0.1 < r["min_clearance_m"] <= r["dc_min_m"] + 1e-9


def test_campaign_defaults_to_the_default_preset(tmp_path):
    from dualarm.cli import build_parser
    from dualarm.geometry.presets import DEFAULT_PRESET

    args = build_parser().parse_args(["campaign", "--out", str(tmp_path)])
    assert args.preset == DEFAULT_PRESET and args.geometry is None  # None: by the arms
    with pytest.raises(ValueError, match="no collision meshes"):
        run_campaign(tmp_path / "p", QUICK_GRID, jobs=1, preset="paper", geometry="meshes",
                     progress=False, figure=False)
    assert not (tmp_path / "p" / "campaign.csv").exists()


def test_quick_campaign_on_the_iiwa14_meshes(tmp_path):
    """The iiwa14 preset, MuJoCo contacts between the links' mesh hulls. Motion III at
    150 N fast: without the monitor the hands' links touch (link 7 on link 7'), the
    paper's switch keeps them apart."""
    pytest.importorskip("pybullet_data")
    rows = run_campaign(tmp_path, QUICK_GRID, jobs=1, progress=False, figure=False,
                        preset="iiwa14")
    by = {r["policy"]: r for r in rows}
    assert {r["geometry"] for r in rows} == {"meshes"}
    assert {r["preset"] for r in rows} == {"iiwa14"}
    assert by["none"]["contact"] and by["none"]["min_clearance_pair"] == "link7-link7'"
    assert not by["paper"]["contact"] and by["paper"]["min_clearance_m"] > 0.03
    for r in rows:
        # the hull gap (every 10th tick) agrees with MuJoCo's contacts (every tick)
        assert r["contact"] == (r["min_clearance_m"] < 0.0)
        assert 0.0 < r["peak_force_N"] <= 150.0 + 1e-9
        # the fitted capsules contain the links' meshes, hence their hulls: the hull gap
        # of links that move is never below the monitor's dc (every moving pair)
        assert r["min_clearance_m"] >= r["dc_min_m"] - 1e-9
    assert "system: preset iiwa14; contact geometry: meshes" in (tmp_path /
                                                                   "campaign.md").read_text()



def _stat(pid) -> list[str] | None:
    """The fields of /proc/PID/stat after the command (state, ppid, ...), None if gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_the_workers_end_with_the_campaign_when_it_is_terminated(tmp_path):
    """SIGTERM (as `timeout` or systemd send it) to a campaign of 2 workers: the workers
    end with it, none simulates on as an orphan."""
    import os
    import signal
    import subprocess
    import sys
    import time

    kids: list[int] = []
    proc = subprocess.Popen([sys.executable, "-m", "dualarm", "campaign", "--quick", "--jobs",
                             "2", "--out", str(tmp_path), "--quiet", "--no-figures"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def children() -> list[int]:
        return [int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit()
                and (f := _stat(d.name)) is not None and int(f[1]) == proc.pid]

    def alive(pid) -> bool:
        f = _stat(pid)
        return f is not None and f[0] != "Z"

    try:
        deadline = time.monotonic() + 120
        while len(kids) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            kids = children()
        assert len(kids) >= 2, "the campaign's workers did not start"
        time.sleep(1.0)   # past their initializer: simulating
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
        deadline = time.monotonic() + 30
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.2)
        left = [k for k in kids if alive(k)]
        assert not left, f"workers {left} outlived the terminated campaign"
    finally:
        if proc.poll() is None:
            proc.kill()
        for k in kids:   # a failure here leaves no orphans behind
            if alive(k):
                os.kill(k, signal.SIGKILL)
