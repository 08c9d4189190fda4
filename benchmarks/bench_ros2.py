"""Latency of the ROS 2 bridge on loopback: JointState published -> monitor answer received.

Starts ``dualarm ros2 --loopback`` in a subprocess (its own interpreter, as in use), plays
two arms from this process (left and right alternately, ``--rate`` Hz per arm, each
JointState stamped with CLOCK_REALTIME at the write) and takes the bridge's
``/dualarm/status`` answers in a thread; the answer's header.stamp is the stamp of the
JointState that made the tick, so latency = time the answer is taken here - that stamp
(both on this host's clock). Also reports the bridge's own figure (take -> last of its
five writes, from its JSON summary), the answers per message sent, and the faults seen.

    python benchmarks/bench_ros2.py [--rate 500] [--seconds 10] [--domain 150]
    python benchmarks/bench_ros2.py --bag 20000     # read_bag + replay of a written bag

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
    args = ap.parse_args()
    if args.bag:
        return bench_bag(args.bag)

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
        [sys.executable, "-m", "dualarm", "ros2", "--loopback", "--domain",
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
