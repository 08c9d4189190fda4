"""Figures: written, non-empty PNGs, also with NaN forces, faults, no system, one row."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from dualarm import DualArmSystem, plots
from dualarm.analysis.replay import replay
from dualarm.logs import Log, read_log, write_log
from tests.support import DATA

SYSTEM = DualArmSystem.paper()
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def log() -> Log:
    return replay(read_log(DATA / "replay_small.csv"), SYSTEM)


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG, f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def check_pngs(paths, out_dir: Path, prefix: str = "") -> None:
    assert [p.name for p in paths] == [f"{prefix}{n}" for n in plots.FIGURE_NAMES]
    for p in paths:
        assert p.parent == out_dir
        assert p.stat().st_size > 20_000
        w, h = png_size(p)
        assert w >= 1000 and h >= 500


def test_figures_are_written(log, tmp_path):
    paths = plots.write_figures(log, tmp_path / "figs", system=SYSTEM, title="motion I")
    check_pngs(paths, tmp_path / "figs")


def test_prefix_and_no_system(log, tmp_path):
    paths = plots.write_figures(log, tmp_path, prefix="motion_II_")
    check_pngs(paths, tmp_path, "motion_II_")


def test_nan_forces_draw_the_stiffness(log, tmp_path):
    rec = read_log(DATA / "replay_small_deg.csv")
    out = replay(rec, SYSTEM, degrees=True)
    assert np.isnan(out.force_left).all()
    check_pngs(plots.write_figures(out, tmp_path, system=SYSTEM), tmp_path)
    fig = plots._fig_force(plots._mpl(), out, SYSTEM, "real robot")
    assert "no forces in this log" in fig.get_suptitle()
    fig = plots._fig_force(plots._mpl(), log, SYSTEM, "")
    assert "force" in fig.get_suptitle() and "no forces" not in fig.get_suptitle()


def test_faults_and_missing_values(log, tmp_path):
    bad = replay(log, SYSTEM)
    bad.q_left[50:60] = np.nan   # replayed into faults
    bad = replay(bad, SYSTEM)
    bad.t[3] = np.nan             # a row without a time is left out
    bad.force_right[:] = np.nan   # one arm's force missing
    bad.key_right[80:90] = np.nan
    assert np.count_nonzero(bad.state == "fault") >= 10
    check_pngs(plots.write_figures(bad, tmp_path, system=SYSTEM), tmp_path)


def test_all_faults_and_one_row(tmp_path):
    n = 5
    log = Log.empty(n)
    log.t = np.arange(n) * 1e-3
    log.state[:] = "fault"
    log.fault[:] = "missing_left"
    log.stiffness_left[:] = 3000.0
    log.stiffness_right[:] = 3000.0
    plots.write_figures(log, tmp_path / "a", system=SYSTEM)
    one = replay(read_log(DATA / "replay_small.csv"), SYSTEM)
    single = Log.empty(1)
    for name in ("t", "q_left", "q_right", "key_left", "key_right", "d", "dc", "pair",
                 "state", "stiffness_left", "stiffness_right", "fault", "force_left"):
        setattr(single, name, getattr(one, name)[:1].copy())
    for p in plots.write_figures(single, tmp_path / "b"):
        assert p.read_bytes()[:8] == PNG


def test_key_points_from_joint_angles_when_missing(log, tmp_path):
    """A log with q but no key point columns: with a system, the model is still drawn."""
    stripped = replay(log, SYSTEM)
    stripped.key_left[:] = np.nan
    stripped.key_right[:] = np.nan
    kl, kr = plots._key_points_full(stripped, SYSTEM)
    np.testing.assert_allclose(kl[:, 1:], log.key_left, atol=1e-12)
    np.testing.assert_allclose(kr[:, 0], np.broadcast_to(SYSTEM.base_right[:3, 3], (200, 3)))
    kl, _ = plots._key_points_full(stripped, None)
    assert np.isnan(kl).all()


def test_plot_log_file(log, tmp_path):
    write_log(tmp_path / "run.csv", log)
    paths = plots.plot_log_file(tmp_path / "run.csv", tmp_path / "fig", system=SYSTEM)
    check_pngs(paths, tmp_path / "fig")


def test_validation(log, tmp_path):
    with pytest.raises(ValueError, match="at least one row"):
        plots.write_figures(Log.empty(0), tmp_path)
    with pytest.raises(ValueError, match="`log` to be a Log"):
        plots.write_figures({"t": [0]}, tmp_path)
    with pytest.raises(ValueError, match="`system` to be a DualArmSystem"):
        plots.write_figures(log, tmp_path, system="paper")
    with pytest.raises(ValueError, match="`prefix`"):
        plots.write_figures(log, tmp_path, prefix="../x")


def test_envelope_keeps_extremes_and_order():
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.5, 1.5, 100_003))
    y = np.cumsum(rng.normal(size=t.size))
    y[1000:5000] = np.nan
    tt, yy = plots._envelope(t, y, 2000)
    assert tt.size <= 2002 and np.all(np.diff(tt) >= 0)
    assert np.nanmax(yy) == np.nanmax(y) and np.nanmin(yy) == np.nanmin(y)
    assert np.isnan(yy).any()
    short_t, short_y = plots._envelope(t[:50], y[:50], 2000)
    np.testing.assert_array_equal(short_t, t[:50])
    np.testing.assert_array_equal(short_y, y[:50])


def test_spans_merge_close_runs():
    t = np.arange(10.0)
    mask = np.array([0, 1, 1, 0, 1, 0, 0, 0, 1, 0], dtype=bool)
    assert plots._spans(t, mask, 0.5) == [(1.0, 2.0), (4.0, 1.0), (8.0, 1.0)]
    assert plots._spans(t, mask, 1.5) == [(1.0, 4.0), (8.0, 1.5)]
    assert plots._spans(t, np.zeros(10, dtype=bool), 0.5) == []


def test_missing_matplotlib_is_one_line_that_says_what_to_install(log, tmp_path, monkeypatch,
                                                                  capsys):
    import sys

    from dualarm.cli import main

    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(ImportError, match=r'pip install "dualarm\[plot\]"'):
        plots.write_figures(log, tmp_path)
    write_log(tmp_path / "run.csv", log)
    assert main(["plot", str(tmp_path / "run.csv"), "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'pip install "dualarm[plot]"' in err[0]


def test_fault_rows_draw_no_dc_and_are_no_closest_approach(log):
    from matplotlib.figure import Figure

    bad = log.take(slice(None))
    k = int(np.nanargmin(bad.dc))
    bad.state = bad.state.copy()
    bad.state[k - 3:k + 3] = "fault"  # e.g. out of limits: dc from angles not judged
    picks = dict(plots._instants(bad))
    assert picks["closest approach"] not in range(k - 3, k + 3)
    fig = plots._fig_distance(Figure, bad, SYSTEM, "")
    line = next(ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("dc ="))
    y = np.asarray(line.get_ydata(), dtype=float)
    assert np.isnan(y[k - 3:k + 3]).all() and np.isfinite(y[:k - 3]).all()


def test_streamed_figure_data_draws_the_same_figures(log, tmp_path):
    data = plots.FigureData()
    for s in range(0, len(log), 37):
        data.add(log.take(slice(s, s + 37)))
    compact = data.log()
    assert compact.q_left.strides == (0, 0)  # no memory for the angles
    a = plots.write_figures(log, tmp_path / "a", system=SYSTEM, title="x")
    b = data.write(tmp_path / "b", system=SYSTEM, title="x")
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes(), pa.name


def test_key_point_a_of_a_urdf_arm_is_its_own_not_the_base_origin():
    """A URDF arm's key point A need not be the base origin (key_links): the 3D panel's A
    comes from the arm's key point definition, for rows that carry key points B..E."""
    pybullet_data = pytest.importorskip("pybullet_data")
    pytest.importorskip("yourdfpy")
    from dualarm import Arm
    from dualarm.model.paper import paper_base_transforms

    urdf = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf"
    links = [("lbr_iiwa_link_0", (0.0, 0.0, 0.1)), "lbr_iiwa_link_2", "lbr_iiwa_link_4",
             "lbr_iiwa_link_6", "lbr_iiwa_link_7"]
    arms = {s: Arm.from_urdf(urdf, "lbr_iiwa_link_0", "lbr_iiwa_link_7", key_links=links,
                             name=s) for s in ("left", "right")}
    T_l, T_r = paper_base_transforms()
    system = DualArmSystem(left=arms["left"], right=arms["right"], base_left=T_l,
                           base_right=T_r, radius=0.15, threshold=0.2, pairs="all")
    rng = np.random.default_rng(5)
    ql, qr = rng.uniform(-1, 1, (2, 3, 7))
    kl, kr = system.key_points(ql, qr)
    log = Log.empty(3)
    log.q_left, log.q_right = ql, qr
    log.key_left, log.key_right = kl[:, 1:], kr[:, 1:]
    got_l, got_r = plots._key_points_full(log, system)
    np.testing.assert_allclose(got_l, kl, atol=1e-12)
    np.testing.assert_allclose(got_r, kr, atol=1e-12)
    assert not np.allclose(kl[:, 0], T_l[:3, 3])  # A is 0.1 m up the base, not its origin


def test_a_plateau_of_the_minimum_is_labelled_as_one(tmp_path, monkeypatch):
    # a log's dc has 1 um resolution: several rows can share the minimum
    log = replay(read_log(DATA / "replay_small.csv"), SYSTEM, "paper")
    dc = np.array(log.dc, dtype=np.float64)
    k = int(np.nanargmin(dc))
    dc[k + 1:k + 4] = dc[k]
    log.dc = dc
    labels = []

    def keep(fig, path, **kw):
        labels.extend(t.get_text() for ax in fig.axes for t in
                      (ax.get_legend().get_texts() if ax.get_legend() else ()))
        labels.extend(t.get_text() for leg in fig.legends for t in leg.get_texts())
        return Path(path)

    monkeypatch.setattr(plots, "save_png", keep)
    plots.write_figures(log, tmp_path, system=SYSTEM)
    want = (f"min dc = {dc[k]:.3f} m at t = {log.t[k]:.3f} .. {log.t[k + 3]:.3f} s "
            "(4 rows)")
    assert want in labels, labels


def test_shading_judged_with_another_df_than_drawn_says_so(log):
    """plot --config with another df draws that df; the shading is the log's own states,
    judged with the log's df, and its label says so."""
    from matplotlib.figure import Figure

    def shading(system):
        fig = plots._fig_distance(Figure, log, system, "")
        return [p.get_label() for p in fig.axes[0].collections
                if p.get_label().startswith("detected")]

    assert shading(SYSTEM)[0].startswith("detected (dc < df): ")
    other = shading(SYSTEM.replace(threshold=0.25))[0]
    assert other.startswith("detected as recorded (dc < the log's df, 0.200 m): ")
