"""Latency of the ROS 2 bridge on loopback: JointState published -> monitor answer received.

Starts ``dualarm ros2 --localhost`` in a subprocess (its own interpreter, as in use), plays
two arms from this process (left and right alternately, ``--rate`` Hz per arm, each
JointState stamped with CLOCK_REALTIME at the write) and takes the bridge's
``/dualarm/status`` answers in a thread; the answer's header.stamp is the stamp of the
JointState that made the tick, so latency = time the answer is taken here - that stamp
(both on this host's clock). Also reports the bridge's own figure (take -> last of its
five writes, from its JSON summary), the answers per message sent, and the faults seen.

    python benchmarks/bench_ros2.py [--rate 500] [--seconds 10] [--domain 150]
    python benchmarks/bench_ros2.py --bag 20000     # read_bag + replay of a written bag

Against a Fast DDS node set up as rmw_fastrtps does (tests/service/fastdds/ros2_arms.cpp,
built here with g++; needs Debian's libfastrtps-dev and libfastcdr-dev):

    python benchmarks/bench_ros2.py --fastdds [--rate 100] [--qos system] [--seconds 20]
        # stale ticks while both arms publish, the detection of a silent arm, the data
        # lost at the start; the bridge with default options plus --localhost
    python benchmarks/bench_ros2.py --discovery 5 [--node-localhost humble|jazzy]
        # both start orders, 5 tries each: the time until data flows both ways

Figures depend on the machine's load: state the number of other busy processes with them.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=500.0, help="messages per arm per second")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--domain", type=int, default=150 + os.getpid() % 50)
    ap.add_argument("--timeout", type=float, default=0.005, help="the bridge's stale timeout")
    ap.add_argument("--bag", type=int, default=0, metavar="N",
                    help="instead: write a bag of N JointState per arm (1 kHz, sqlite3 and "
                         "MCAP) and time read_bag and replay_bag")
    ap.add_argument("--fastdds", action="store_true",
                    help="instead: the bridge against the Fast DDS node (stale share, "
                         "detection, start loss)")
    ap.add_argument("--discovery", type=int, default=0, metavar="N",
                    help="instead: N discovery tries in each start order with the Fast DDS "
                         "node")
    ap.add_argument("--qos", default="system", choices=("system", "sensor", "default"),
                    help="the Fast DDS node's QoS (--fastdds, --discovery)")
    ap.add_argument("--node-localhost", default="humble", choices=("humble", "jazzy"),
                    help="the Fast DDS node's localhost setup (ROS_LOCALHOST_ONLY=1 on Humble "
                         "or ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on Jazzy)")
    ap.add_argument("--bridge-timeout", type=float, default=None,
                    help="give the bridge --timeout (default: its period-derived watchdog)")
    args = ap.parse_args()
    if args.bag:
        return bench_bag(args.bag)
    if args.fastdds:
        return bench_fastdds(args)
    if args.discovery:
        return bench_discovery(args)

    from dualarm.service import ros2

    os.environ["CYCLONEDDS_URI"] = ros2.LOOPBACK_URI
    from cyclonedds.core import (
        InstanceState,
        Policy,
        Qos,
        ReadCondition,
        SampleState,
        ViewState,
        WaitSet,
    )
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    R = ros2.ros_types()
    env = dict(os.environ)
    bridge = subprocess.Popen(
        [sys.executable, "-m", "dualarm", "ros2", "--localhost", "--domain",
         str(args.domain), "--timeout", str(args.timeout)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    q_rel = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
                Policy.History.KeepLast(10),
                Policy.DataRepresentation(use_cdrv0_representation=True))
    dp = DomainParticipant(args.domain)
    w = {s: DataWriter(dp, Topic(dp, f"rt/{s}/joint_states", R.JointState), qos=q_rel)
         for s in ("left", "right")}
    rd = DataReader(dp, Topic(dp, "rt/dualarm/status", R.DiagnosticArray),
                    qos=Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
                            Policy.History.KeepLast(1000),
                            Policy.DataRepresentation(use_cdrv0_representation=True)))
    end = time.monotonic() + 30
    while not (all(x.get_matched_subscriptions() for x in w.values())
               and rd.get_matched_publications()):
        if time.monotonic() > end or bridge.poll() is not None:
            print("the bridge was not discovered:", bridge.stderr.read() if bridge.poll()
                  is not None else "timeout", file=sys.stderr)
            bridge.kill()
            return 1
        time.sleep(0.01)

    lat: list[int] = []
    faults: dict[str, int] = {}
    answers = [0]
    stop = threading.Event()
    ws = WaitSet(dp)
    ws.attach(ReadCondition(rd, SampleState.Any | ViewState.Any | InstanceState.Any))

    def receive() -> None:
        while not stop.is_set():
            ws.wait(duration(milliseconds=50))
            for s in rd.take(N=1000):
                now = time.time_ns()
                if not isinstance(s, R.DiagnosticArray):
                    continue
                answers[0] += 1
                v = {kv.key: kv.value for kv in s.status[0].values}
                if v["fault"]:
                    faults[v["fault"]] = faults.get(v["fault"], 0) + 1
                if v["trigger"] != "watchdog":
                    lat.append(now - (s.header.stamp.sec * 10**9 + s.header.stamp.nanosec))

    th = threading.Thread(target=receive, daemon=True)
    th.start()
    names = [f"joint_{k}" for k in range(1, 8)]
    rng = np.random.default_rng(0)
    period = 1.0 / args.rate
    sent = 0
    t_next = time.perf_counter()
    t_end = t_next + args.seconds
    while t_next < t_end:
        for side in ("left", "right"):
            t_next += period / 2
            delay = t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            q = rng.uniform(-0.5, 0.5, 7)
            st = time.time_ns()
            w[side].write(R.JointState(
                header=R.Header(stamp=R.Time(sec=st // 10**9, nanosec=st % 10**9)),
                name=names, position=list(q), velocity=[], effort=[]))
            sent += 1
    time.sleep(0.5)
    stop.set()
    th.join(5)
    bridge.send_signal(signal.SIGTERM)
    out, _ = bridge.communicate(timeout=30)
    summary = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    a = np.asarray(lat, dtype=np.float64) / 1e3
    load = os.getloadavg()
    print(f"ROS 2 bridge on loopback, {args.rate:g} Hz per arm for {args.seconds:g} s, "
          f"timeout {args.timeout} s; load average {load[0]:.2f} on {os.cpu_count()} cores")
    print(f"sent {sent} JointState, {answers[0]} answers taken "
          f"(bridge ticks {summary.get('ticks')}, by trigger {summary.get('ticks_by_trigger')}; "
          f"accepted {summary.get('accepted')}, superseded {summary.get('superseded')})")
    if a.size:
        print(f"end to end (write -> answer taken), us: p50 {np.percentile(a, 50):.0f}, "
              f"p99 {np.percentile(a, 99):.0f}, max {a.max():.0f} ({a.size} answers)")
    print(f"bridge (take -> last write), us: {summary.get('latency_us')}")
    print(f"faults in the answers: {dict(sorted(faults.items())) or 'none'}; bridge "
          f"faults {summary.get('faults')}; write errors {summary.get('write_errors')}")
    return 0


ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
NODE_SRC = ROOT / "tests" / "service" / "fastdds" / "ros2_arms.cpp"


def build_node():
    """Compile the Fast DDS node into build/fastdds/ (again when the source is newer)."""
    out = ROOT / "build" / "fastdds" / "ros2_arms"
    if not out.exists() or out.stat().st_mtime < NODE_SRC.stat().st_mtime:
        out.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["g++", "-std=c++17", "-O2", str(NODE_SRC), "-o", str(out),
                        "-lfastrtps", "-lfastcdr", "-lpthread"], check=True)
    return out


def start_bridge(domain: int, log, *extra) -> tuple:
    """``dualarm ros2 --localhost`` in its own process; returns (process, wall ns when its
    DDS participant existed: the moment it printed its second line)."""
    bridge = subprocess.Popen(
        [sys.executable, "-m", "dualarm", "ros2", "--localhost", "--domain", str(domain),
         *(["--log", str(log)] if log else []), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    while True:
        line = bridge.stderr.readline()
        if not line:
            raise RuntimeError("the bridge did not start: " + "".join(lines))
        lines.append(line)
        if "watchdog:" in line:
            ready = time.time_ns()
            break
    threading.Thread(target=lambda: lines.extend(bridge.stderr), daemon=True).start()
    return bridge, ready, lines


def stop_bridge(bridge) -> dict:
    bridge.send_signal(signal.SIGTERM)
    out, _ = bridge.communicate(timeout=60)
    return json.loads(out.strip().splitlines()[-1])


def node_events(text: str) -> list:
    return [json.loads(x) for x in text.splitlines() if x.startswith("{")]


def bench_fastdds(args) -> int:
    """The bridge (default options, --localhost) against the Fast DDS node: the share of
    stale ticks while both arms publish, the detection of the left arm falling silent
    (the right arm goes on for 1 s), the data not taken at the start."""
    import tempfile
    from collections import Counter

    from dualarm.logs import read_log

    node = build_node()
    with tempfile.TemporaryDirectory() as tmp:
        log = os.path.join(tmp, "bridge.csv")
        extra = [] if args.bridge_timeout is None else ["--timeout", str(args.bridge_timeout)]
        load0 = os.getloadavg()
        bridge, _, err = start_bridge(args.domain, log, *extra)
        res = subprocess.run(
            [str(node), "--domain", str(args.domain), "--localhost", args.node_localhost,
             "--rate", str(args.rate), "--seconds", str(args.seconds), "--left-seconds",
             str(args.seconds - 1.0), "--qos", args.qos, "--listen", "/dualarm",
             "--wait-match", "--linger", "1"], capture_output=True, text=True, timeout=600)
        load1 = os.getloadavg()
        summary = stop_bridge(bridge)
        ev = node_events(res.stdout)
        rec = read_log(log, required=("t",))   # the one log reader (its system line too)
    nsum = [e for e in ev if e["event"] == "summary"][-1]
    t = np.asarray(rec.t, dtype=np.float64)
    fault = np.asarray(rec.fault).astype(str)
    seq_l = np.array([int(x or 0) for x in rec.extra["seq_left"]])
    seq_r = np.array([int(x or 0) for x in rec.extra["seq_right"]])
    rows = range(len(rec))
    both = np.flatnonzero((seq_l > 0) & (seq_r > 0))
    i0 = int(both[0]) if both.size else 0
    i_last_l = int(np.argmax(seq_l == seq_l.max()))  # the tick that took the last left one
    win = slice(i0, i_last_l + 1)
    held = (np.asarray(rec.extra["held"]).astype(str) == "1") if "held" in rec.extra \
        else np.zeros(len(rec), dtype=bool)
    # a held tick keeps the reason of the fault it holds: counted apart
    stale_all = np.char.startswith(fault[win].astype(str), "stale_")
    stale = stale_all & ~held[win]
    after = np.flatnonzero((np.arange(len(rows)) > i_last_l) & (fault == "stale_left"))
    detect = (t[after[0]] - t[i_last_l]) * 1e3 if after.size else float("nan")
    t_sent_l = np.array([float(x or "nan") for x in rec.extra["t_sent_left"]])
    first_taken = np.nanmin(t_sent_l) * 1e9 if np.isfinite(t_sent_l).any() else float("nan")
    lost_ms = (first_taken - nsum["first_stamp"]["left"]) / 1e6
    print(f"Fast DDS node ({args.node_localhost} localhost, {args.qos} QoS) at {args.rate:g} "
          f"Hz per arm for {args.seconds:g} s (left stops 1 s earlier) -> dualarm ros2 "
          f"--localhost {' '.join(extra)}; load average {load0[0]:.2f} before, "
          f"{load1[0]:.2f} after, {os.cpu_count()} cores")
    print(f"sent {nsum['sent']}, accepted {summary['accepted']}, superseded "
          f"{summary['superseded']}; watchdog {summary['watchdog']}")
    print(f"while both arms publish: {int(stale.sum())} stale of {stale.size} ticks "
          f"({100 * stale.mean():.2f} %), and {int((stale_all & held[win]).sum())} ticks of "
          f"the fault hold after them; all fault ticks in the window (held too): "
          f"{dict(Counter(str(x) for x in fault[win] if x))}")
    ts = t[win][stale] - t[i0]   # the stale ticks themselves, not the hold
    print(f"  their times after both arms were first heard, s: "
          f"{', '.join(f'{x:.3f}' for x in ts[:20])}{' ...' if ts.size > 20 else ''}")
    print(f"left arm silent: stale_left {detect:.1f} ms after the tick that took its last "
          f"message")
    print(f"start: the first left message taken was written {lost_ms:.0f} ms after the "
          f"node's first one (node waited for its writers to match)")
    print("bridge lines:", "".join(x for x in err if "period" in x).strip())
    return 0


def bench_discovery(args) -> int:
    """Both start orders, ``args.discovery`` tries each: the time from the later start
    until the bridge takes the node's data and until the node receives the bridge's
    status (bridge participant creation and node start as wall clock)."""
    node = build_node()
    res = {"bridge first": [], "node first": []}
    load0 = os.getloadavg()
    for k in range(args.discovery):
        for order in res:
            dom = (args.domain + 7 * k + (order == "node first")) % 233
            if order == "bridge first":
                bridge, ready, _ = start_bridge(dom, None)
                time.sleep(1.0)
                r = subprocess.run([str(node), "--domain", str(dom), "--localhost",
                                    args.node_localhost, "--rate", str(args.rate), "--seconds",
                                    "8", "--qos", args.qos, "--listen", "/dualarm", "--linger",
                                    "0.5"], capture_output=True, text=True, timeout=120)
                ev = node_events(r.stdout)
                start = ev[0]["wall_ns"]
            else:
                p = subprocess.Popen([str(node), "--domain", str(dom), "--localhost",
                                      args.node_localhost, "--rate", str(args.rate),
                                      "--seconds", "14", "--qos", args.qos, "--listen",
                                      "/dualarm", "--linger", "0.5"],
                                     stdout=subprocess.PIPE, text=True)
                time.sleep(2.0)
                bridge, ready, _ = start_bridge(dom, None)
                out, _ = p.communicate(timeout=120)
                ev = node_events(out)
                start = ready
            summary = stop_bridge(bridge)
            st = [e for e in ev if e["event"] == "summary"][-1]["status"]
            t0 = ev[0]["wall_ns"]
            to_node = (t0 + st["first_t"] * 1e9 - start) / 1e9 if st["first_t"] >= 0 else None
            ml = st["min_stamp_left"]
            to_bridge = (ml - start) / 1e9 if ml > 0 else None
            res[order].append((to_bridge, to_node, summary["accepted"]))
    print(f"discovery, Fast DDS node {args.node_localhost} localhost ({args.qos} QoS, "
          f"{args.rate:g} Hz) and dualarm ros2 --localhost, {args.discovery} tries per order; "
          f"load average {load0[0]:.2f} before, {os.getloadavg()[0]:.2f} after")
    for order, xs in res.items():
        print(f"  {order}: s from the later start until the bridge judged the node's data / "
              f"the node had the bridge's status:")
        for a, b, acc in xs:
            fa = "never" if a is None else f"{a:.2f}"
            fb = "never" if b is None else f"{b:.2f}"
            print(f"    {fa} / {fb}  (accepted {acc})")
    return 0


def bench_bag(n: int) -> int:
    """Time read_bag + replay_bag on bags of n messages per arm (1 kHz, offset 0.5 ms)."""
    import tempfile
    from pathlib import Path

    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from dualarm import DualArmSystem
    from dualarm.analysis.bags import read_bag, replay_bag

    ts = get_typestore(Stores.ROS2_HUMBLE)
    JS = ts.types["sensor_msgs/msg/JointState"]
    H = ts.types["std_msgs/msg/Header"]
    Tm = ts.types["builtin_interfaces/msg/Time"]
    names = [f"joint_{k}" for k in range(1, 8)]
    system = DualArmSystem.paper()
    rng = np.random.default_rng(0)
    t0 = 1_700_000_000_000_000_000
    with tempfile.TemporaryDirectory() as tmp:
        for storage in (StoragePlugin.SQLITE3, StoragePlugin.MCAP):
            path = Path(tmp) / storage.name.lower()
            with Writer(path, version=9, storage_plugin=storage) as w:
                c = {s: w.add_connection(f"/{s}/joint_states", "sensor_msgs/msg/JointState",
                                         typestore=ts) for s in ("left", "right")}
                for k in range(n):
                    for j, s in enumerate(("left", "right")):
                        t = t0 + k * 1_000_000 + j * 500_000
                        m = JS(header=H(stamp=Tm(sec=t // 10**9, nanosec=t % 10**9),
                                        frame_id=""), name=names,
                               position=rng.uniform(-0.5, 0.5, 7), velocity=np.zeros(0),
                               effort=np.zeros(0))
                        w.write(c[s], t, bytes(ts.serialize_cdr(m, JS.__msgtype__)))
            t1 = time.perf_counter()
            bag = read_bag(path, left_topic="/left/joint_states",
                           right_topic="/right/joint_states", system=system)
            t2 = time.perf_counter()
            res = replay_bag(bag, system)
            t3 = time.perf_counter()
            import tracemalloc

            tracemalloc.start()
            kept = read_bag(path, left_topic="/left/joint_states",
                            right_topic="/right/joint_states", system=system)
            cur, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            del kept
            print(f"{storage.name.lower()}: read_bag memory (tracemalloc) {cur / (2 * n):.0f} "
                  f"B/message kept, {peak / (2 * n):.0f} B/message peak")
            print(f"{storage.name.lower()}: {2 * n} messages -> {len(bag)} rows "
                  f"({int(np.count_nonzero(res.state == 'fault'))} fault rows): read_bag "
                  f"{t2 - t1:.2f} s ({1e6 * (t2 - t1) / (2 * n):.1f} us/message), "
                  f"replay {t3 - t2:.2f} s; load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
