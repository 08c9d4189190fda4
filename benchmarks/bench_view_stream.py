"""The monitor's latency p99 with and without a viewer attached, during the load test.

Each run is one ``dualarm loadtest``-style load (2 arms x RATE Hz on loopback against a
``dualarm monitor`` process, the same generator as ``dualarm loadtest``). Runs rotate
through three modes: "none" = ``dualarm monitor`` as loadtest starts it; "subscriber" =
the same with ``--publish`` and a bare StatusSubscriber process reading the stream (the
monitor's side of the cost alone); "viewer" = ``--publish`` and a ``dualarm view
--monitor`` process subscribed (no browser: on the ward the page is on a tablet, not on
the monitor's machine; without a browser the viewer reads the stream but draws nothing).
Rotating makes the slow drift of a shared machine hit every column alike.

    python benchmarks/bench_view_stream.py [--rounds 3] [--duration 10] [--rate 1000]

Prints one markdown row per run, then the medians of p99 with / without.

    python benchmarks/bench_view_stream.py --micro

times ``StatusPublisher.offer`` itself in this process (a MonitorServer, one subscriber):
the cost on a tick that does not publish and on one that does (encode + one sendto), for
the unsigned stream and the signed one (+ one HMAC tag per subscriber).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dualarm.service import loadtest as LT


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


_SUBSCRIBER = """
import sys, signal
from dualarm.service.keys import load_keys
from dualarm.service.status_stream import StatusSubscriber
sub = StatusSubscriber(("127.0.0.1", int(sys.argv[1])),
                       key=load_keys(sys.argv[2], arms=("status",)).status)
run = [True]
signal.signal(signal.SIGINT, lambda *_: run.__setitem__(0, False))
while run[0]:
    sub.poll(0.05)
sub.close()
"""


def one_run(mode: str, duration: float, rate: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="dualarm-viewbench-") as wd:
        extra: tuple[str, ...] = ()
        viewer = None
        pport = _free_udp_port()
        if mode != "none":
            extra = ("--publish", f"127.0.0.1:{pport}")
        from dualarm.service import protocol as P

        keys = P.generate_keys()
        key_file = P.write_keys(Path(wd) / "keys", keys)
        proc, addr, stats = LT.start_server(wd, extra=extra, key_file=key_file)
        try:
            if mode != "none":
                cmd = ([sys.executable, "-m", "dualarm", "view", "--monitor",
                        f"127.0.0.1:{pport}", "--listen", "127.0.0.1:0", "--key-file",
                        str(key_file)] if mode == "viewer"
                       else [sys.executable, "-c", _SUBSCRIBER, str(pport), str(key_file)])
                viewer = subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL)
                time.sleep(3.0)   # up and subscribed before the load starts
            gen = LT.drive_arms(addr, duration, rate, LT.Scenario(np.random.default_rng(0)),
                                keys=keys, stop=lambda: proc.send_signal(signal.SIGINT),
                                stopped=lambda: proc.poll() is not None)
        finally:
            srv = LT.stop_server(proc, stats)
            if viewer is not None:
                viewer.send_signal(signal.SIGINT)
                viewer.wait(60)
    lat = srv["latency_us"]
    return {"mode": mode, "p50": lat["p50"], "p99": lat["p99"], "max": lat["max"],
            "n": lat["count"], "rtt_p99": max(gen["left"]["rtt_us"]["p99"],
                                              gen["right"]["rtt_us"]["p99"])}


def micro(n: int = 20000, *, signed: bool = False) -> None:
    from dualarm.distance.system import DualArmSystem
    from dualarm.monitor import CollisionMonitor
    from dualarm.service.server import MonitorServer
    from dualarm.service.status_stream import StatusPublisher, StatusSubscriber

    system = DualArmSystem.paper()
    from dualarm.service.protocol import generate_keys

    keys = generate_keys()
    srv = MonitorServer(system, keys=keys, listen=("127.0.0.1", 0),
                        status_interval=None)
    key = keys.status if signed else None
    pub = StatusPublisher(("127.0.0.1", 0), rate=1000.0, system=system, key=key)
    sub = StatusSubscriber(pub.address, renew=0.0, key=key)   # renews on every poll
    q = np.full(7, 0.2)
    res = CollisionMonitor(system).step(0.0, q, -q)
    sub.poll(0.0)
    idle, busy = [], []
    clock = time.perf_counter_ns
    for k in range(n):
        now = 10**9 + k * 2_000_000          # every call is due (2 ms > 1 ms period)
        t0 = clock()
        pub.offer(now, srv, res, q, -q)
        busy.append(clock() - t0)
        t0 = clock()
        pub.offer(now + 1, srv, res, q, -q)  # not due
        idle.append(clock() - t0)
        if k % 500 == 0:
            sub.poll(0.0)                    # drain, renew
    assert pub.sent >= n - 1, (pub.sent, pub.lost)
    kind = "signed" if signed else "unsigned"
    for name, v in (("not publishing", idle), (f"publishing {kind} (1 subscriber)", busy)):
        a = np.asarray(v) / 1e3
        print(f"offer() {name}: median {np.median(a):.2f} us, p99 "
              f"{np.percentile(a, 99):.2f} us, n = {a.size}")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    sub.close()
    pub.close()
    srv.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--micro", action="store_true")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    a = ap.parse_args()
    if a.micro:
        micro()
        micro(signed=True)
        return
    load = os.getloadavg()[0]
    print(f"2 arms x {a.rate:g} Hz, {a.duration:g} s per run, {a.rounds} rounds of 3 runs, "
          f"load average {load:.1f} on {os.cpu_count()} cores at the start\n")
    print("| run | attached | server p50 (us) | server p99 (us) | max (us) | ticks | "
          "client RTT p99 (us) |\n|---|---|---|---|---|---|---|")
    res = []
    k = 0
    modes = ("none", "subscriber", "viewer")
    for i in range(a.rounds):
        for j in range(3):
            m = modes[(i + j) % 3]
            k += 1
            r = one_run(m, a.duration, a.rate)
            res.append(r)
            print(f"| {k} | {m} | {r['p50']:.1f} | {r['p99']:.1f} | "
                  f"{r['max']:.0f} | {r['n']} | {r['rtt_p99']:.1f} |", flush=True)
    med = {m: float(np.median([r["p99"] for r in res if r["mode"] == m])) for m in modes}
    print("\nmedian server p99: " + ", ".join(f"{m} {v:.1f} us" for m, v in med.items())
          + f"; load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
