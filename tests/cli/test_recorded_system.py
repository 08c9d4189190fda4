"""One system per recording: the simulation's log replayed, analysed, plotted, viewed and
fed with no options gives the simulation's dc; --preset on it says what differs."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from dualarm.cli import main
from dualarm.geometry.presets import DEFAULT_PRESET, preset
from dualarm.logs import read_log, write_log

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    """``dualarm simulate --motion I --duration 1.5 --approach-time 0.6`` with no system
    option: the arms come close, the monitor detects."""
    out = tmp_path_factory.mktemp("sim")
    assert main(["simulate", "--motion", "I", "--duration", "1.5", "--approach-time", "0.6",
                 "--out", str(out), "--quiet", "--no-figures"]) == 0
    return out / "motion_I.csv"


def test_the_simulation_records_the_default_system(sim_log):
    log = read_log(sim_log)
    assert log.system is not None and log.system.name == DEFAULT_PRESET
    assert len(np.unique(log.dc)) > 100 and "detected" in set(log.state)
    assert sim_log.read_text().startswith("# dualarm.system {")


def test_replay_with_no_options_reproduces_the_simulations_dc(sim_log, tmp_path, capsys):
    assert main(["replay", str(sim_log), "--out", str(tmp_path), "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert (f"system: preset {DEFAULT_PRESET} (sha256 " in out
            and "recorded in motion_I.csv" in out)
    sim, rep = read_log(sim_log), read_log(tmp_path / "replay.csv")
    assert len(rep) == len(sim) > 900
    np.testing.assert_array_equal(rep.dc, sim.dc)          # the CSV text, exactly
    # (the closest pair may differ where two pairs that share a key point tie: same dc)
    assert list(rep.state) == list(sim.state)
    assert rep.system.digest == sim.system.digest          # and it records the same system
    # the same log as Parquet (full float64 there, the CSV's 6 decimals here)
    write_log(tmp_path / "sim.parquet", sim)
    assert main(["replay", str(tmp_path / "sim.parquet"), "--out", str(tmp_path / "p"),
                 "--no-figures"]) == 0
    np.testing.assert_allclose(read_log(tmp_path / "p" / "replay.parquet").dc, sim.dc,
                               atol=5e-7, rtol=0)


def test_replay_with_no_options_uses_the_recorded_policy(tmp_path, capsys):
    from dualarm.monitor import StiffnessPolicy, settings_from_record

    out = tmp_path / "sim"
    assert main(["simulate", "--motion", "I", "--duration", "1.5", "--approach-time", "0.6",
                 "--policy", "smooth", "--out", str(out), "--quiet", "--no-figures"]) == 0
    sim = read_log(out / "motion_I.csv")
    assert settings_from_record(sim.system.monitor) == (StiffnessPolicy("smooth"), 0.0)
    ramp = (sim.stiffness_left > 100) & (sim.stiffness_left < 3000)
    assert ramp.any()                      # the smooth policy's ramp: not the paper's switch
    assert main(["replay", str(out / "motion_I.csv"), "--out", str(tmp_path / "r"),
                 "--no-figures"]) == 0
    assert "policy smooth (recorded in motion_I.csv)" in capsys.readouterr().out
    rep = read_log(tmp_path / "r" / "replay.csv")
    np.testing.assert_array_equal(rep.stiffness_left, sim.stiffness_left)
    assert list(rep.state) == list(sim.state) and rep.system.monitor == sim.system.monitor
    # --policy over the recorded one: used, and the line says it is not the recorded one
    assert main(["replay", str(out / "motion_I.csv"), "--out", str(tmp_path / "p"),
                 "--no-figures", "--policy", "paper"]) == 0
    assert ("policy paper (from --policy with the parameters recorded in motion_I.csv, NOT "
            "the recorded smooth)" in capsys.readouterr().out)
    paper = read_log(tmp_path / "p" / "replay.csv")
    assert set(np.unique(paper.stiffness_left)) <= {100.0, 3000.0}
    assert settings_from_record(paper.system.monitor)[0].kind == "paper"
    # a fleet analysis that replays it (another system) replays it with its policy
    from dualarm.analysis.fleet import analyze_session
    from dualarm.logs import log_system

    paper_system = log_system(preset("paper").system, name="paper")
    got = analyze_session(out / "motion_I.csv", system=paper_system)
    assert got["replayed"] and got["policy"] == "smooth" and not got["error"]
    smooth = analyze_session(out / "motion_I.csv", system=paper_system, policy="smooth")
    keys = ("rows", "min_dc", "detections", "detected_rows", "time_below_df_s", "fault_rows")
    assert [got[k] for k in keys] == [smooth[k] for k in keys]
    assert analyze_session(out / "motion_I.csv", system=paper_system,
                           policy="hysteresis")["policy"] == "hysteresis"
    assert analyze_session(out / "motion_I.csv")["policy"] == ""   # summarised as recorded
    # a damaged record is one error naming the file, nothing written
    bad = tmp_path / "bad.csv"
    bad.write_text((out / "motion_I.csv").read_text().replace('"policy":"smooth"',
                                                              '"policy":"gentle"', 1))
    assert main(["replay", str(bad), "--out", str(tmp_path / "b"), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "bad.csv: the recorded monitor settings: " in err and "'gentle'" in err
    assert "give --policy (or a [monitor] table) and --fault-hold" in err
    assert not (tmp_path / "b" / "replay.csv").exists()
    # with both settings given, it is replayed, and the line says the record was not used
    assert main(["replay", str(bad), "--out", str(tmp_path / "b"), "--no-figures",
                 "--policy", "smooth", "--fault-hold", "0"]) == 0
    assert ("policy smooth (the settings recorded in bad.csv are damaged, not used)"
            in capsys.readouterr().out)


def test_another_preset_on_a_recorded_log_says_what_differs(sim_log, tmp_path, capsys):
    assert main(["replay", str(sim_log), "--out", str(tmp_path), "--no-figures",
                 "--preset", "paper"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("system:")]
    assert len(lines) == 1
    assert lines[0].startswith("system: preset paper (sha256 ")
    assert (f"NOT the one recorded in motion_I.csv (preset {DEFAULT_PRESET} (sha256 "
            in lines[0] and lines[0].endswith("they differ in radii, pairs"))
    assert read_log(tmp_path / "replay.csv").system.name == "paper"
    assert main(["replay", str(sim_log), "--out", str(tmp_path / "same"), "--no-figures",
                 "--preset", DEFAULT_PRESET]) == 0
    assert "as recorded in motion_I.csv" in capsys.readouterr().out


def test_analyze_and_plot_with_no_options_use_the_recorded_system(sim_log, tmp_path, capsys):
    pytest.importorskip("distributed")
    from dualarm.analysis.fleet import analyze

    sim = read_log(sim_log)
    rows = analyze([str(sim_log)], tmp_path, processes=False, workers=1, figures=False)
    ok = sim.fault == ""
    assert rows[0]["min_dc_m"] == float(np.min(sim.dc[ok]))
    assert rows[0]["system"] == sim.system.label and not rows[0]["replayed"]
    # a joint-only copy that records no system (as from elsewhere) is replayed with the
    # default and gives the same minimum (to the CSV's 6 decimals)
    joints = sim.take(slice(None))
    joints.system = None
    write_log(tmp_path / "joints.csv", joints, columns=("t", *[c for c in sim.present
                                                              if c.startswith("q_")]))
    assert read_log(tmp_path / "joints.csv").system is None
    rows = analyze([str(tmp_path / "joints.csv")], tmp_path / "j", processes=False,
                   workers=1, figures=False)
    assert rows[0]["replayed"]
    assert rows[0]["min_dc_m"] == pytest.approx(float(np.min(sim.dc[ok])), abs=5e-7)
    assert rows[0]["system_note"] == "records no system: judged with the default preset"
    assert main(["plot", str(sim_log), "--out", str(tmp_path / "fig")]) == 0
    assert "recorded in motion_I.csv" in capsys.readouterr().out


def test_view_of_the_log_draws_its_recorded_system(sim_log, capsys):
    pytest.importorskip("viser")
    assert main(["view", str(sim_log), "--listen", "127.0.0.1:0", "--duration", "0.2"]) == 0
    assert "recorded in motion_I.csv" in capsys.readouterr().out


def test_plot_refuses_another_system_on_a_full_log(sim_log, tmp_path, capsys):
    """plot draws the recorded rows: with another system they would be credited to it
    (the paper's radii name the default's detections), so it is refused, naming the
    replay that gives them; the recorded system itself is drawn."""
    code = main(["plot", str(sim_log), "--out", str(tmp_path / "p"), "--preset", "paper"])
    err = capsys.readouterr().err
    assert code == 2 and "plot draws motion_I.csv's rows as recorded" in err
    assert f"dualarm replay {sim_log} --preset paper --out DIR" in err
    assert not (tmp_path / "p").exists() or not any((tmp_path / "p").iterdir())
    assert main(["plot", str(sim_log), "--out", str(tmp_path / "q"), "--preset",
                 DEFAULT_PRESET]) == 0


def test_view_replays_a_full_log_shown_with_another_system_or_policy(sim_log, tmp_path,
                                                                     capsys):
    """A full log shown with another system, a policy, or recording none is replayed from
    its joint angles for the view (the verdicts drawn are those of the system named);
    with its own system it is shown as recorded."""
    pytest.importorskip("viser")

    def view(*argv, log=sim_log):
        assert main(["view", str(log), "--listen", "127.0.0.1:0", "--duration", "0.1",
                     *argv]) == 0
        return capsys.readouterr().out

    assert "replayed from its joint angles" not in view()
    assert "replayed from its joint angles (another system than recorded)" in view(
        "--preset", "paper")
    assert "replayed from its joint angles (a policy is given)" in view("--policy",
                                                                         "hysteresis")
    assert "replayed from its joint angles (--degrees is given)" in view("--degrees")
    from dualarm.config import config_to_toml

    rec_cfg = tmp_path / "rec.toml"     # the recorded system, with a fault hold
    rec_cfg.write_text(config_to_toml(read_log(sim_log).system.system, defaults=False)
                       + "\n[service]\nfault_hold = 0.3\n", encoding="utf-8")
    assert "replayed from its joint angles (a fault hold is given)" in view(
        "--config", str(rec_cfg))
    bare = read_log(sim_log)
    bare.system = None
    write_log(tmp_path / "bare.csv", bare)
    assert "replayed from its joint angles (bare.csv records no system)" in view(
        log=tmp_path / "bare.csv")


def test_the_default_monitor_fed_the_log_gives_the_simulations_dc(sim_log, tmp_path, capsys):
    """Both arms of the log sent to a monitor started with no system option (the default
    preset), row by row in lockstep: its answers carry the dc of the recording."""
    from dualarm.analysis.replay import replay
    from dualarm.cli._common import load_system_arg
    from dualarm.service import Client, MonitorServer
    from dualarm.service import protocol as P

    keys = P.generate_keys()
    system = load_system_arg(None).system      # what `dualarm monitor` judges with
    sim = read_log(sim_log)
    want = replay(sim, sim.system.system).dc  # the recording's dc, unrounded
    srv = MonitorServer(system, listen=("127.0.0.1", 0), timeout=0.5, keys=keys,
                        status_interval=None)
    th = threading.Thread(target=srv.serve, daemon=True)
    th.start()
    got = {}
    try:
        with Client("left", srv.address, key=keys) as left, \
                Client("right", srv.address, key=keys) as right:
            for k in range(0, len(sim), 10):
                left.send_joint_state(sim.q_left[k])
                right.send_joint_state(sim.q_right[k])
                end = time.monotonic() + 10
                while time.monotonic() < end:   # the answer that judged both of row k
                    m = right.receive(0.05)
                    if m is not None and m.seq_right == right.seq and m.seq_left == left.seq:
                        got[k] = m.clearance
                        break
                while left.receive(0.0) is not None:
                    pass
    finally:
        srv.stop()
        th.join(30)
        srv.close()
    assert len(got) == len(range(0, len(sim), 10))
    k = np.array(sorted(got))
    np.testing.assert_array_equal([got[i] for i in k], want[k])
    np.testing.assert_allclose([got[i] for i in k], sim.dc[k], atol=5e-7)  # CSV decimals
    # dualarm feed says which system the log records
    srv2 = MonitorServer(system, listen=("127.0.0.1", 0), timeout=0.5, protocol=1,
                         status_interval=None)
    th2 = threading.Thread(target=srv2.serve, daemon=True)
    th2.start()
    try:
        h, p = srv2.address
        main(["feed", "--arm", "left", "--from", str(sim_log), "--protocol", "1",
              "--server", f"{h}:{p}", "--duration", "0.05"])
    finally:
        srv2.stop()
        th2.join(30)
        srv2.close()
    out = capsys.readouterr().out
    assert f"records the system preset {DEFAULT_PRESET} (sha256 " in out
    assert "judged with policy paper, fault hold 0.0 s; the monitor judges with its own" in out


def test_replay_and_view_take_the_same_settings_from_a_log(tmp_path):
    """One rule for replay and view: the recorded policy and fault hold unless an option
    says otherwise, an override named NOT the recorded one, the recorded parameters that
    differ listed."""
    from dualarm.cli import build_parser
    from dualarm.cli.analysis import replay_settings
    from dualarm.config import load_config
    from dualarm.logs import REPLAY_COLUMNS, log_system
    from dualarm.monitor import StiffnessPolicy, settings_record

    rec = log_system(preset("paper").system,
                     monitor=settings_record(StiffnessPolicy("hysteresis", band=0.05), 0.1))
    from tests.support import DATA

    log = read_log(DATA / "replay_small.csv")
    write_log(tmp_path / "j.csv", log, columns=REPLAY_COLUMNS, system=rec)
    path = str(tmp_path / "j.csv")
    back = read_log(path).system
    cfg = load_config(None)

    def settings(*argv, command="replay"):
        args = build_parser().parse_args([command, path, *argv] + (
            ["--out", str(tmp_path / "o")] if command == "replay" else []))
        return replay_settings(args, cfg, back, path)

    st = settings()
    assert st.policy == StiffnessPolicy("hysteresis", band=0.05) and st.fault_hold == 0.1
    assert st.policy_why == "recorded in j.csv" and st.fault_hold_why == "recorded in j.csv"
    assert settings(command="view") == st
    # a policy name alone is a kind over the recorded parameters (as --policy over a
    # [monitor] table); a [monitor] table is a policy of its own
    st = settings("--policy", "hysteresis", "--fault-hold", "0")
    assert st.policy == StiffnessPolicy("hysteresis", band=0.05) and st.fault_hold == 0.0
    assert st.policy_why == "from --policy, as recorded in j.csv"
    assert st.fault_hold_why == "--fault-hold, NOT the 0.1 s recorded in j.csv"
    st = settings("--policy", "smooth")
    assert st.policy == StiffnessPolicy("smooth", band=0.05)
    assert st.policy_why == ("from --policy with the parameters recorded in j.csv, NOT the "
                             "recorded hysteresis")
    table = tmp_path / "m.toml"
    table.write_text('[monitor]\npolicy = "hysteresis"\n', encoding="utf-8")
    args = build_parser().parse_args(["replay", path, "--out", str(tmp_path / "o")])
    st = replay_settings(args, load_config(table), back, path)
    assert st.policy.band == 0.02
    assert st.policy_why == ("from [monitor] of --config, NOT the one recorded in j.csv "
                             "(hysteresis, band 0.05)")
    assert settings("--fault-hold", "0.1").fault_hold_why == "--fault-hold, as recorded"


def test_analyze_replays_with_the_recorded_fault_hold_under_another_policy(tmp_path):
    from dualarm.analysis.fleet import analyze_session
    from dualarm.analysis.replay import Summary, replay
    from dualarm.logs import REPLAY_COLUMNS, log_system
    from dualarm.monitor import settings_record
    from tests.support import DATA

    system = preset("paper").system
    rec = log_system(system, monitor=settings_record("hysteresis", 0.1))
    log = read_log(DATA / "replay_small.csv")
    log.q_left = log.q_left.copy()
    log.q_left[40, 2] = np.nan                       # a fault the hold extends
    write_log(tmp_path / "j.csv", log, columns=REPLAY_COLUMNS, system=rec)
    for policy in (None, "smooth"):
        got = analyze_session(tmp_path / "j.csv", policy=policy)
        acc = Summary(threshold=system.threshold)
        acc.add(replay(read_log(tmp_path / "j.csv"), system, policy or "hysteresis",
                       fault_hold=0.1))
        want = acc.result()
        assert got["fault_rows"] == want["fault_rows"] > 1        # the hold is kept
        assert got["detections"] == want["detections"]
    assert analyze_session(tmp_path / "j.csv", fault_hold=0.0)["fault_rows"] == 1


def test_analyze_policy_name_keeps_each_sessions_recorded_parameters(tmp_path):
    """analyze --policy NAME is the kind over each session's recorded parameters, as in
    replay: a session recorded with a hysteresis band of 0.1 m is judged with that band."""
    from dualarm.analysis.fleet import analyze_session
    from dualarm.analysis.replay import replay
    from dualarm.logs import REPLAY_COLUMNS, log_system
    from dualarm.monitor import StiffnessPolicy, settings_record
    from tests.support import DATA

    system = preset("paper").system
    recorded = StiffnessPolicy("smooth", band=0.1)
    rec = log_system(system, monitor=settings_record(recorded, 0.0))
    write_log(tmp_path / "j.csv", read_log(DATA / "replay_small.csv"),
              columns=REPLAY_COLUMNS, system=rec)
    got = analyze_session(tmp_path / "j.csv", policy="hysteresis")
    log = read_log(tmp_path / "j.csv")
    kept = np.count_nonzero(replay(log, system, recorded.with_kind("hysteresis")).state
                            == "detected")
    default = np.count_nonzero(replay(log, system, "hysteresis").state == "detected")
    assert kept != default                     # the band changes the verdict of this log
    assert got["detected_rows"] == kept and got["policy"] == "hysteresis"


def test_the_policy_line_names_its_source_when_the_log_records_none(tmp_path):
    from dualarm.cli import build_parser
    from dualarm.cli.analysis import replay_settings
    from dualarm.config import load_config
    from tests.support import DATA

    path = str(DATA / "replay_small.csv")
    cfg = load_config(None)

    def why(*argv):
        args = build_parser().parse_args(["replay", path, "--out", str(tmp_path), *argv])
        return replay_settings(args, cfg, read_log(path).system, path).policy_why

    assert why() == "the default: replay_small.csv records no monitor settings"
    assert why("--policy", "smooth") == "from --policy"


def test_a_recorded_system_beyond_the_bounds_is_named_when_it_judges(tmp_path, capsys):
    from dualarm.cli import main
    from dualarm.logs import log_system
    from tests.support import DATA

    waived = preset("paper").system.replace(radius=0.007, allow_out_of_range=["radius"])
    write_log(tmp_path / "w.csv", read_log(DATA / "replay_small.csv"), system=log_system(waived))
    assert main(["replay", str(tmp_path / "w.csv"), "--out", str(tmp_path / "o"),
                 "--no-figures"]) == 0
    out = capsys.readouterr().out
    assert ('recorded in w.csv; WARNING: a radius of 0.007 m is below 0.02 m: it does not '
            'cover an arm\'s link' in out and '(it was built with "radius" waived)' in out)
    # the same system from --config: the same warning, whatever the log records
    from dualarm.config import config_to_toml

    (tmp_path / "w.toml").write_text(config_to_toml(waived), encoding="utf-8")
    for log in (tmp_path / "w.csv", DATA / "replay_small.csv"):
        assert main(["replay", str(log), "--config", str(tmp_path / "w.toml"), "--out",
                     str(tmp_path / log.stem), "--no-figures"]) == 0
        out = capsys.readouterr().out
        assert "WARNING: a radius of 0.007 m is below 0.02 m" in out, out
