"""Time of one joint-state datagram through the monitor's tick engine, in process, by stage.

Run:  python benchmarks/bench_engine.py [--n 20000] [--preset NAME] [--profile]
                                        [--against DIR --rounds 5]

20 000 protocol-2 joint-state datagrams (HMAC-SHA256, both arms alternating every 0.5 ms,
the load test's path on the default system ``iiwa7-covered`` or ``--preset``, policy
``paper``, the
commands' fault hold) go through :meth:`Engine.on_datagram`, each followed by the binary
log record the server queues for its log writer (the row with its latency); no socket, no
pipe. Prints:

(a) the time of that per datagram: p50 / p99 / max / mean over the 20 000 (each timed
    with ``time.perf_counter_ns``; the first 2 000 are a warm-up, not counted);
(b) the whole and each stage timed alone on the same datagrams, as the fastest mean of a
    chunk of 50 consecutive datagrams over 3 passes (so a chunk in which the process was
    preempted on a loaded host does not count): decode, tag verify, receiver state,
    monitor step (distance kernel, policy), answers (packing, signing), log row (the
    engine's row, the record), the engine's own tick (the whole less the stages);
(c) with ``--profile``: cProfile's own time per function over the same loop, summed by
    stage (cProfile's own overhead inflates small functions: read it as shares);
(d) with ``--against DIR``: (a)'s p50 and p99 of this tree and of the source tree DIR
    (its ``src``), run alternately in fresh processes ``--rounds`` times each, with the
    load after each round, and the ratios of the medians.

The load average (``os.getloadavg``) before and after is printed with the figures.
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import platform
import pstats
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _host import cpu_model  # benchmarks/ is the script's directory

ROOT = Path(__file__).resolve().parents[1]
N = 20_000
WARM = 2_000
PERIOD_NS = 500_000     # one datagram every 0.5 ms: two arms at 1 kHz
T0_NS = 10 ** 9
KEYS = (bytes(range(32)), bytes(range(100, 132)))
_QL = np.array([1.31, 1.28, 0.33, -0.8, -0.02, 1.35, 0.0])
_QR = np.array([-0.92, -0.13, 1.03, -0.92, -1.15, -0.35, 1.28])


def datagrams(n: int) -> list[bytes]:
    """n joint states, left and right alternating, along the load test's path."""
    from dualarm.service import protocol as P

    keys = P.ArmKeys(*KEYS)
    out = []
    for i in range(n):
        arm = "left" if i % 2 == 0 else "right"
        t = i * PERIOD_NS / 1e9
        s = 0.5 - 0.5 * math.cos(2 * math.pi * t / 4.0)
        q = ((_QL if arm == "left" else _QR) * s).tolist()
        out.append(P.encode_joint_state(arm=arm, seq=i // 2 + 1, epoch=7, t=t, q=q,
                                        key=keys))
    return out


def new_engine(system: str | None = None):
    from dualarm.geometry.presets import DEFAULT_PRESET, preset
    from dualarm.monitor import DEFAULT_FAULT_HOLD
    from dualarm.service import protocol as P
    from dualarm.service.engine import Engine

    return Engine(preset(system or DEFAULT_PRESET).system, "paper", timeout=0.005,
                  keys=P.ArmKeys(*KEYS), fault_hold=DEFAULT_FAULT_HOLD, epoch=9, t0_ns=T0_NS)


def _record_fn():
    """The server's per-row packing: a row and its latency into the log sink's block of
    records (a tree without blocks, for --against: one record per row)."""
    from dualarm.service import logrow

    into = getattr(logrow, "pack_row_into", None)
    if into is None:
        return logrow.pack_row
    size = logrow.RECORD.size
    block = bytearray(14 * size)
    k = [0]

    def record(row, latency_ns):
        into(block, k[0] * size, row, latency_ns)
        k[0] = (k[0] + 1) % 14

    return record


def end_to_end(n: int, system: str | None = None) -> np.ndarray:
    """Per-datagram time, ns: on_datagram + the log record, (n - WARM,) after the warm-up."""
    eng = new_engine(system)
    data = datagrams(n)
    record = _record_fn()
    addrs = (("127.0.0.1", 40001), ("127.0.0.1", 40002))
    pc = time.perf_counter_ns
    lat = np.empty(n, dtype=np.int64)
    on = eng.on_datagram
    for i, d in enumerate(data):
        a = pc()
        out = on(d, T0_NS + i * PERIOD_NS, addrs[i & 1])
        record(out.row, 50_000)
        lat[i] = pc() - a
    if eng.ticks != n:
        raise SystemExit(f"expected {n} ticks, got {eng.ticks}")
    return lat[WARM:]


CHUNK = 50


def _min_chunk_mean(fn, items, repeat: int = 3, setup=None) -> float:
    """Time per item of ``for x in items: fn(x)``, us: the loop timed in chunks of CHUNK
    items, the smallest chunk mean of ``repeat`` passes (``setup()`` before each pass). A
    chunk in which the process was preempted or its caches were flushed by another process
    is slower; the fastest chunk is the cost of the code itself."""
    best = math.inf
    pc = time.perf_counter_ns
    for _ in range(repeat):
        if setup is not None:
            setup()
        for k in range(0, len(items) - CHUNK + 1, CHUNK):
            chunk = items[k:k + CHUNK]
            a = pc()
            for x in chunk:
                fn(x)
            best = min(best, (pc() - a) / CHUNK)
    return best / 1e3


def stages(n: int, system: str | None = None) -> list[tuple[str, float]]:
    """Each stage alone on the recorded inputs of the same run: (name, mean us)."""
    import hmac

    from dualarm.monitor import DEFAULT_FAULT_HOLD, StiffnessPolicy
    from dualarm.monitor.policy import (
        new_carry,
        new_step_work,
        record_bytes,
        unchecked_policy_step,
    )
    from dualarm.service import protocol as P
    from dualarm.service import wire
    from dualarm.service.logrow import LogRow

    data = datagrams(n)
    keys = P.ArmKeys(*KEYS)
    key_of = (keys.left, keys.right)
    eng = new_engine(system)
    addrs = (("127.0.0.1", 40001), ("127.0.0.1", 40002))
    outs = [eng.on_datagram(d, T0_NS + i * PERIOD_NS, addrs[i & 1])
            for i, d in enumerate(data)]
    msgs = [P.decode(d, accept=(P.MSG_JOINT_STATE,), keys=keys) for d in data]
    tag, cmp = wire.tag, hmac.compare_digest

    def verify(d):
        mv = memoryview(d)
        cmp(tag(key_of[d[6]], mv[:-16]), mv[-16:])

    def decode(d):  # the receiver's decode
        wire.decode_joint_state(d, keys=keys)

    # the monitor's inputs as the engine gives them: both arms' latest q (float64 arrays),
    # the tick's t and the watchdog's fault
    ql = qr = None
    steps = []
    for i, m in enumerate(msgs):
        if m.arm == "left":
            ql = np.asarray(m.q, dtype=np.float64)
        else:
            qr = np.asarray(m.q, dtype=np.float64)
        f = outs[i].row.fault
        steps.append((outs[i].row.t, ql, qr, f if f.startswith(("missing", "stale")) else ""))
    mon = eng.monitor

    kern = eng.system.kernel
    cfg, buf = kern.single_config(check_limits=True), kern.new_buffer()
    ev = kern.evaluate_one

    def distance(p):
        ev(p[1], p[2], cfg, buf)

    pb = record_bytes(StiffnessPolicy(kind="paper").params(eng.system.threshold,
                                                          fault_hold=DEFAULT_FAULT_HOLD))
    cb = record_bytes(new_carry())
    wf, wi = new_step_work()
    pol_in = [(1e-3, o.result.clearance if not o.result.fault else math.nan,
               0, math.nan, 0) for o in outs]
    nan = math.nan

    def policy(x):
        unchecked_policy_step(pb, cb, wf, wi, x[0], x[1], x[2], x[3], x[4], nan, nan, nan)

    verdicts = []
    for i, o in enumerate(outs):
        r = o.result
        verdicts.append((P.TickVerdict(9, (T0_NS + i * PERIOD_NS) / 1e9, r.distance,
                                       r.clearance, o.threshold, r.stiffness_left,
                                       r.stiffness_right, o.row.seq_left, o.row.seq_right,
                                       o.tick, r.pair, r.state, r.fault, o.trigger,
                                       o.force_left, o.force_right), o.row.t_sent_left,
                         o.row.t_sent_right))
    pack2 = P.pack_state_commands

    def answers(v):  # both at once, as the engine packs them
        pack2(v[0], 5, v[1], key_of[0], None, 5, v[2], key_of[1], None)

    bodies = [memoryview(o.answers[0][1])[:-16] for o in outs[1:]]

    def signing(b):
        tag(key_of[0], b)
        tag(key_of[1], b)

    rows = [tuple(o.row) for o in outs]
    new_tuple = tuple.__new__

    def row_make(v):
        new_tuple(LogRow, v)

    record = _record_fn()

    def record_one(r):
        record(r, 50_000)

    e2e = {}

    def e2e_setup():
        e2e["eng"] = new_engine(system)
        e2e["rec"] = _record_fn()

    def e2e_one(i):
        out = e2e["eng"].on_datagram(data[i], T0_NS + i * PERIOD_NS, addrs[i & 1])
        e2e["rec"](out.row, 50_000)

    rc_state = {}

    def rc_setup():
        rc_state["rc"] = P.JointStateReceiver.for_system(eng.system, keys=keys)

    def rc_one(d):
        rc_state["rc"].accept(d)

    def mon_one(x):  # the engine's step on its float64 buffers
        mon.step_arrays(x[0], x[1], x[2], x[3])

    m = _min_chunk_mean
    total = m(e2e_one, list(range(n)), setup=e2e_setup)
    rec_t = m(rc_one, data, setup=rc_setup)
    mon_t = m(mon_one, steps[1:], setup=mon.reset)  # steps[0]: the right arm not heard yet
    dec = m(decode, data)
    ver = m(verify, data)
    dist = m(distance, steps[1:])
    pol = m(policy, pol_in)
    ans = m(answers, verdicts)
    sig = m(signing, bodies)
    mk = m(row_make, rows)
    rec = m(record_one, [o.row for o in outs])
    parts = [("decode (header, payload, JointState)", dec - ver),
             ("tag verify (HMAC-SHA256)", ver),
             ("receiver state (limits, seq, epoch)", rec_t - dec),
             ("monitor step", mon_t), ("  of which the distance kernel", dist),
             ("  of which the policy (compiled)", pol),
             ("  of which the rest (checks, result record)", mon_t - dist - pol),
             ("answers, both arms", ans), ("  of which signing (2 tags)", sig),
             ("log row (the engine's LogRow)", mk), ("log record (into the sink's block)", rec)]
    own = rec_t + mon_t + ans + mk + rec
    parts.append(("the engine's own tick (watchdog, statistics, records; by difference)",
                  total - own))
    parts.append(("total: on_datagram + log record", total))
    return parts


_STAGE_OF = (  # (module path part, function name or "*") -> stage, first match wins
    (("distance", "*"), "monitor step: distance"),
    (("_kernels_aot", "*"), "monitor step: distance"),
    (("evaluate_one", "*"), "monitor step: distance"),
    (("monitor/policy", "*"), "monitor step: policy"),
    (("policy_kernel", "*"), "monitor step: policy"),
    (("monitor/_kernels", "*"), "monitor step: policy"),
    (("monitor/monitor", "*"), "monitor step: conversion, result"),
    (("service/wire", "tag"), "tag (verify and sign)"),
    (("service/wire", "_pads"), "tag (verify and sign)"),
    (("_hashlib", "*"), "tag (verify and sign)"),
    (("compare_digest", "*"), "tag (verify and sign)"),
    (("service/wire", "decode"), "decode"),
    (("service/wire", "decode_joint_state"), "decode"),
    (("service/wire", "pack_state_command"), "answers (packing)"),
    (("service/wire", "pack_state_commands"), "answers (packing)"),
    (("service/receiver", "*"), "receiver state"),
    (("service/logrow", "*"), "log row, record"),
    (("service/engine", "*"), "engine (tick, statistics)"),
)


def _stage(key) -> str:
    path, _line, fn = key
    where = f"{path}:{fn}"
    for (part, name), stage in _STAGE_OF:
        if part in where and (name == "*" or name == fn):
            return stage
    if "<string>" in path:
        return "record construction (generated __init__/__new__)"
    return "other (builtins: struct, numpy, ...)"


def profile(n: int, system: str | None = None) -> list[tuple[str, float]]:
    """cProfile's own time per function over end_to_end, summed by stage: (stage, share)."""
    pr = cProfile.Profile()
    pr.enable()
    end_to_end(n, system)
    pr.disable()
    st = pstats.Stats(pr)
    by: dict[str, float] = {}
    total = 0.0
    for key, (_cc, _nc, tt, _ct, _callers) in st.stats.items():
        if key[2] in ("end_to_end", "datagrams", "new_engine", "encode_joint_state",
                      "_floats", "_check_uint", "_seal", "_key_bytes", "_arm_id"):
            continue   # the benchmark's own set-up
        s = _stage(key)
        by[s] = by.get(s, 0.0) + tt
        total += tt
    return sorted(((k, v / total) for k, v in by.items()), key=lambda kv: -kv[1])


def _p50_p99_in(src: Path, n: int) -> tuple[float, float]:
    """(a)'s p50 and p99, us, of the source tree ``src`` in a fresh process."""
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import bench_engine as b; "
            "import numpy as np; lat = b.end_to_end(int(sys.argv[2])); "
            "print(*np.percentile(lat, [50, 99]))")
    env = dict(os.environ, PYTHONPATH=str(src / "src"))
    out = subprocess.run([sys.executable, "-c", code, str(ROOT / "benchmarks"), str(n)],
                         env=env, capture_output=True, text=True, check=True)
    p50, p99 = out.stdout.split()[-2:]
    return float(p50) / 1e3, float(p99) / 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=N, help=f"datagrams (default {N})")
    ap.add_argument("--profile", action="store_true", help="cProfile breakdown by stage")
    ap.add_argument("--against", type=Path, metavar="DIR",
                    help="another source tree: p50 of both, alternately, in fresh processes")
    ap.add_argument("--rounds", type=int, default=5, help="rounds of --against (default 5)")
    ap.add_argument("--preset", metavar="NAME",
                    help="the system (a preset; default the commands' default system)")
    args = ap.parse_args()
    import dualarm

    load0 = os.getloadavg()
    lat = end_to_end(args.n, args.preset)
    p = np.percentile(lat, [50, 99]) / 1e3
    print(f"# bench_engine: {time.strftime('%Y-%m-%d %H:%M')} UTC, {cpu_model()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}, kernel "
          f"{dualarm.kernel_info()['single']}, system {args.preset or 'default'}, load "
          f"{load0[0]:.2f}")
    print(f"\non_datagram + log record, {lat.size} datagrams after {WARM} warm-up: "
          f"p50 {p[0]:.1f} us, p99 {p[1]:.1f} us, max {lat.max() / 1e3:.1f} us, "
          f"mean {lat.mean() / 1e3:.1f} us")
    print("\n| stage | time per datagram (us, fastest chunk of 50) |\n|---|---|")
    for name, us in stages(args.n, args.preset):
        print(f"| {name} | {us:.2f} |")
    if args.profile:
        print("\n| stage (cProfile own time) | share |\n|---|---|")
        for name, share in profile(args.n, args.preset):
            print(f"| {name} | {100 * share:.1f} % |")
    if args.against is not None:
        print(f"\n| round | this tree p50 / p99 (us) | {args.against} p50 / p99 (us) | load |"
              "\n|---|---|---|---|")
        mine, theirs = [], []
        for k in range(args.rounds):
            mine.append(_p50_p99_in(ROOT, args.n))
            theirs.append(_p50_p99_in(args.against.resolve(), args.n))
            print(f"| {k + 1} | {mine[-1][0]:.1f} / {mine[-1][1]:.1f} | {theirs[-1][0]:.1f} / "
                  f"{theirs[-1][1]:.1f} | {os.getloadavg()[0]:.2f} |")
        a, b = np.median(mine, axis=0), np.median(theirs, axis=0)
        print(f"\nmedians over {args.rounds} rounds (alternating): this tree p50 {a[0]:.1f} / "
              f"p99 {a[1]:.1f} us, {args.against} p50 {b[0]:.1f} / p99 {b[1]:.1f} us; "
              f"ratio {b[0] / a[0]:.2f}x (p50), {b[1] / a[1]:.2f}x (p99)")
    print(f"\nload {load0[0]:.2f} before, {os.getloadavg()[0]:.2f} after")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
