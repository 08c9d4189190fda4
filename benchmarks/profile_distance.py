"""Where the time of a minimum distance goes: one configuration, a batch, the first call.

    python benchmarks/profile_distance.py [--part single|batch|first|all] [--rounds 7]

- ``single``: one configuration of ``DualArmSystem.paper()``, split by subtraction: the
  compiled call alone (preallocated buffer), + the buffer allocation, + the kernel lookup
  and the argument checks, + the result object, + reading every field; beside it the bare
  ``pin.computeDistances`` (if Pinocchio is installed). Each step is a Python function
  timed (CPU time of the thread) over the same configurations; the steps are interleaved
  round by round and the median of per-round medians is printed. Also a cProfile of
  20000 ``min_distance`` calls.
- ``batch``: 10^5 configurations on one thread (CPU time of the thread), split into the
  kernel's phases by compiled drivers that run the phases cumulatively (gather; +
  kinematics; + the exact distance of every pair; + the selection of the closest; + the
  output rows, i.e. the full kernel), the JIT and the ahead-of-time kernel alone; then, wall
  time interleaved round by round, ``min_distance`` of the 10^5 (the public call, on its
  threads) against a bare Pinocchio loop over the same configurations, with the ratio of
  each round. For a breakdown by function of the ahead-of-time kernel (whose symbols
  perf can read) run ``perf record -e cpu-clock`` on a loop of
  ``dualarm._aot.batch_kernel()``.
- ``first``: a fresh process (empty ``NUMBA_CACHE_DIR``): ``import dualarm``, importing
  numba, compiling the batch kernel, and the same with a warm cache.

The drivers of ``batch`` call the kernel's private phase functions
(``dualarm.distance._kernels``): this is a profile of the kernel, not a use of the API.
Prints Markdown; timings on a shared machine vary, so the load average is printed too.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dualarm import DualArmSystem

SEED = 12345
HERE = Path(__file__).resolve().parent


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def per_call(fn, args, reps: int) -> float:
    """Median over reps passes of the mean CPU time of this thread (s) of fn(*a) over args
    (time.thread_time: a pass descheduled by another process does not count)."""
    clock = time.thread_time_ns
    out = []
    for _ in range(reps):
        t0 = clock()
        for a in args:
            fn(*a)
        out.append((clock() - t0) / len(args))
    return float(np.median(out)) * 1e-9


def single(rounds: int) -> None:
    from dualarm import _aot

    system = DualArmSystem.paper()
    rng = np.random.default_rng(SEED)
    lo, up = system.left.lower, system.left.upper
    cfgs = [(rng.uniform(lo, up), rng.uniform(lo, up)) for _ in range(1000)]
    kern = system.kernel
    fn = _aot.kernels().evaluate_one
    cfg = kern.single_config(check_limits=True)
    buf = kern.new_buffer()
    size = kern.buffer_size
    F64 = np.dtype(np.float64)

    def s1_kernel(ql, qr):
        return fn(ql, qr, cfg, buf)

    def s2_alloc(ql, qr):
        return fn(ql, qr, cfg, np.empty(size))

    single_cfg = system._single

    def s3_checks(ql, qr):
        a = ql if (ql.__class__ is np.ndarray and ql.dtype is F64) else np.asarray(ql)
        b = qr if (qr.__class__ is np.ndarray and qr.dtype is F64) else np.asarray(qr)
        if a.shape == (7,) and b.shape == (7,):
            w = np.empty(size)
            return _aot.kernels().evaluate_one(a, b, single_cfg[True], w)
        return None

    def s4_min_distance(ql, qr):
        return system.min_distance(ql, qr)

    def s5_read(ql, qr):
        r = system.min_distance(ql, qr)
        return r.distance, r.clearance, r.pair, r.left_point, r.right_point

    steps = [("compiled call alone, preallocated buffer", s1_kernel),
             ("+ np.empty buffer per call", s2_alloc),
             ("+ argument checks, kernel lookup", s3_checks),
             ("`min_distance` (+ result object, NumPy scalars)", s4_min_distance),
             ("`min_distance` + read all fields", s5_read)]
    query = getattr(system, "distance_query", None)
    if query is not None:
        qa = query()
        qf = query(skip_checks=True)

        def s6_query(ql, qr):
            r = qa.run(ql, qr)
            return r.distance, r.clearance, r.pair, r.left_point, r.right_point

        def s7_query_fast(ql, qr):
            r = qf.run(ql, qr)
            return r.distance, r.clearance, r.pair, r.left_point, r.right_point

        steps += [("`distance_query()` + read all fields", s6_query),
                  ("`distance_query(skip_checks=True)` + read all fields", s7_query_fast)]
    try:
        import pinocchio as pin
        sys.path.insert(0, str(HERE))
        import pinocchio_model

        model, data, geom, gdata = pinocchio_model.build(system)
        qs = [(np.concatenate(c),) for c in cfgs]

        def pin_bare(q):
            pin.computeDistances(model, data, geom, gdata, q)
    except ModuleNotFoundError:
        pin_bare = None
    for _, f in steps:  # warm
        per_call(f, cfgs, 2)
    res = {name: [] for name, _ in steps}
    res["bare `pin.computeDistances`"] = []
    l0 = load()
    for _ in range(rounds):
        for name, f in steps:
            res[name].append(per_call(f, cfgs, 5))
        if pin_bare is not None:
            res["bare `pin.computeDistances`"].append(per_call(pin_bare, qs, 5))
    l1 = load()
    print(f"### one configuration ({rounds} rounds x 5 passes x 1000 configurations; "
          f"{l0} before, {l1} after)\n")
    print("| step | median per call | spread over rounds | added by the step |")
    print("|---|---:|---:|---:|")
    prev = 0.0
    for name, v in res.items():
        if not v:
            continue
        m = float(np.median(v))
        add = f"{(m - prev) * 1e6:+.2f} µs" if name.startswith("+") else ""
        print(f"| {name} | {m * 1e6:.2f} µs | {min(v) * 1e6:.2f}–{max(v) * 1e6:.2f} µs "
              f"| {add} |")
        prev = m
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(20):
        for a in cfgs:
            s5_read(*a)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(8)
    print("\ncProfile of 20000 `min_distance` + reads (tottime):\n```")
    print("\n".join(ln for ln in s.getvalue().splitlines()[4:] if ln.strip())[:2500])
    print("```\n")


def batch(rounds: int) -> None:
    from numba import njit

    import dualarm
    from dualarm import _aot
    from dualarm.distance import _kernels as K

    BLOCK = K.BLOCK

    @njit(cache=False)
    def phases(qL, qR, params, pt, upto, outf, outi):
        nl = int(params[0])
        nr = int(params[2])
        tol = params[4]
        AL = np.empty((nl, BLOCK))
        AR = np.empty((nr, BLOCK))
        code = np.empty((2, BLOCK), dtype=np.int64)
        S = np.empty((12, BLOCK))
        sn = np.empty(BLOCK)
        cs = np.empty(BLOCK)
        kpl = np.empty((K._n_points(params, 0), 3, BLOCK))
        kpr = np.empty((K._n_points(params, 1), 3, BLOCK))
        Pl = np.empty((nl + 1, 12, 1))
        Pr = np.empty((nr + 1, 12, 1))
        npairs = pt.shape[0]
        D = np.empty((npairs, BLOCK))
        Sv = np.empty((npairs, BLOCK))
        Tv = np.empty((npairs, BLOCK))
        deg = np.empty((npairs, BLOCK), dtype=np.bool_)
        best = np.empty((2, BLOCK))
        acc = 0.0
        N = qL.shape[0]
        for k0 in range(0, N, BLOCK):
            m = min(BLOCK, N - k0)
            K._gather_block(qL, k0, m, params, 0, AL, code, True, tol, sn)
            K._gather_block(qR, k0, m, params, 1, AR, code, True, tol, sn)
            if upto >= 1:
                K._fk_block(AL, params, 0, m, S, sn, cs, kpl, Pl)
                K._fk_block(AR, params, 1, m, S, sn, cs, kpr, Pr)
            if upto >= 2:
                K._exact_block(kpl, kpr, m, pt, D, Sv, Tv, deg)
            if upto >= 3:
                K._select_block(kpl, kpr, m, pt, D, Sv, Tv, deg, best)
            if upto >= 4:
                for b in range(m):
                    p0 = int(best[1, b])
                    K._write(kpl, kpr, b, pt, p0, D[p0, b], best[0, b], Sv[p0, b],
                             Tv[p0, b], outf, outi, k0 + b)
            acc += AL[0, 0] + kpl[0, 0, 0] + D[0, 0] + best[0, 0]
        return acc

    system = DualArmSystem.paper()
    kern = system.kernel
    params, pt = kern._params, kern._pairs
    rng = np.random.default_rng(SEED)
    lo, up = system.left.lower, system.left.upper
    N = 100_000
    QL = rng.uniform(lo, up, (N, 7))
    QR = rng.uniform(lo, up, (N, 7))
    outf = np.empty((N, 8))
    outi = np.empty((N, 4), dtype=np.int64)
    ints = np.array([0, 1, 1, 1], dtype=np.int64)
    no_keys = np.empty((0, 2, 5, 3))  # the kernel's key-point output, not wanted
    for u in range(5):
        phases(QL[:100], QR[:100], params, pt, u, outf, outi)
    K.evaluate_serial(QL[:100], QR[:100], params, pt, ints, outf, outi, no_keys)
    system.min_distance(QL[:5000], QR[:5000])
    names = ["gather + limit check", "+ kinematics (both arms)",
             "+ exact distance of the 9 pairs", "+ closest pair (select)",
             "+ output rows (= the kernel's work)"]
    res = {n: [] for n in names}
    res["evaluate_serial (the JIT kernel, 1 thread)"] = []
    fn = _aot.batch_kernel()
    if fn is not None:
        res["evaluate_range (the ahead-of-time kernel, 1 thread)"] = []
    try:
        import pinocchio as pin
        sys.path.insert(0, str(HERE))
        import pinocchio_model

        model, data, geom, gdata = pinocchio_model.build(system)
        Q = np.ascontiguousarray(np.concatenate((QL, QR), axis=1))
    except ModuleNotFoundError:
        pin = None
    walls = {"`min_distance` of the 10^5 (wall)": [], "bare Pinocchio loop (wall)": [],
             "preallocated": [], "ours cpu": [], "pin cpu": []}
    pre_f = np.empty((N, 8))
    pre_i = np.empty((N, 4), dtype=np.int64)
    l0 = load()
    cpu = time.thread_time
    for _ in range(rounds):
        for u, n in enumerate(names):
            t0 = cpu()
            phases(QL, QR, params, pt, u, outf, outi)
            res[n].append(cpu() - t0)
        t0 = cpu()
        K.evaluate_serial(QL, QR, params, pt, ints, outf, outi, no_keys)
        res["evaluate_serial (the JIT kernel, 1 thread)"].append(cpu() - t0)
        if fn is not None:
            t0 = cpu()
            fn(QL, QR, 0, N, params, pt, ints, outf, outi, no_keys)
            res["evaluate_range (the ahead-of-time kernel, 1 thread)"].append(cpu() - t0)
        c0 = time.process_time()  # every thread of the process
        t0 = time.perf_counter()
        system.min_distance(QL, QR)
        walls["`min_distance` of the 10^5 (wall)"].append(time.perf_counter() - t0)
        walls["ours cpu"].append(time.process_time() - c0)
        if fn is not None:
            t0 = time.perf_counter()
            _aot.run_batch(fn, QL, QR, params, pt, ints, pre_f, pre_i,
                           threads=_aot.batch_threads())
            walls["preallocated"].append(time.perf_counter() - t0)
        if pin is not None:
            c0 = cpu()
            t0 = time.perf_counter()
            for i in range(N):
                pin.computeDistances(model, data, geom, gdata, Q[i])
            walls["bare Pinocchio loop (wall)"].append(time.perf_counter() - t0)
            walls["pin cpu"].append(cpu() - c0)
    l1 = load()
    print(f"### batch of {N:,} ({rounds} rounds; {l0} before, {l1} after)\n")
    print("CPU time of this thread (time.thread_time), so other processes count little:\n")
    print("| phases run | CPU best | CPU median | ns per configuration (best) | added (best) |")
    print("|---|---:|---:|---:|---:|")
    prev = 0.0
    for n, v in res.items():
        b = min(v)
        add = f"{(b - prev) / N * 1e9:+.0f} ns" if n.startswith("+") else ""
        print(f"| {n} | {b * 1e3:.1f} ms | {np.median(v) * 1e3:.1f} ms | "
              f"{b / N * 1e9:.0f} | {add} |")
        prev = b
    ours = np.array(walls["`min_distance` of the 10^5 (wall)"])
    print(f"\nWall time, interleaved round by round (kernels: {dualarm.kernel_info()['batch']}, "
          f"{_aot.batch_threads()} threads):\n")
    print("| round | `min_distance` 10^5 | M cfg/s | its CPU (all threads) | kernel alone, "
          "outputs preallocated | bare Pinocchio loop | its CPU | wall ratio | CPU ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    theirs = np.array(walls["bare Pinocchio loop (wall)"]) if pin is not None else None
    pre = walls["preallocated"]
    for r in range(rounds):
        t = f"{theirs[r]:.3f} s" if theirs is not None else "-"
        tc = f"{walls['pin cpu'][r]:.3f} s" if theirs is not None else "-"
        ratio = f"{theirs[r] / ours[r]:.1f}x" if theirs is not None else "-"
        cr = (f"{walls['pin cpu'][r] / walls['ours cpu'][r]:.1f}x" if theirs is not None
              else "-")
        pr = f"{pre[r] * 1e3:.1f} ms" if pre else "-"
        print(f"| {r + 1} | {ours[r] * 1e3:.1f} ms | {N / ours[r] / 1e6:.2f} | "
              f"{walls['ours cpu'][r] * 1e3:.1f} ms | {pr} | {t} | {tc} | {ratio} | {cr} |")
    if theirs is not None:
        ratios = theirs / ours
        cratios = np.array(walls["pin cpu"]) / np.array(walls["ours cpu"])
        print(f"\nwall ratio: median {np.median(ratios):.1f}x, min {ratios.min():.1f}x, "
              f"max {ratios.max():.1f}x over {rounds} rounds; CPU ratio (Pinocchio's CPU / "
              f"ours, all threads): median {np.median(cratios):.1f}x, min "
              f"{cratios.min():.1f}x, max {cratios.max():.1f}x\n")


FIRST = r"""
import os, sys, time
t0 = time.perf_counter()
import numpy as np
import dualarm
t1 = time.perf_counter()
import numba
t2 = time.perf_counter()
from dualarm.distance import _kernels
t3 = time.perf_counter()
s = dualarm.DualArmSystem.paper()
q = np.zeros((3, 7))
s.min_distance(q, q)
t4 = time.perf_counter()
s.min_distance(np.zeros((5000, 7)), np.zeros((5000, 7)))
t5 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
"""


def first(rounds: int) -> None:
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR",)}
    env["PYTHONPATH"] = src
    l0 = load()
    rows = []
    with tempfile.TemporaryDirectory() as warm:
        for k in range(min(rounds, 3)):
            with tempfile.TemporaryDirectory() as cold:
                e = dict(env, NUMBA_CACHE_DIR=warm if k == 0 else cold)
                out = subprocess.run([sys.executable, "-c", FIRST], env=e, check=True,
                                     capture_output=True, text=True).stdout
                rows.append(("cold", [float(x) for x in out.split()]))
        for _ in range(min(rounds, 3)):
            e = dict(env, NUMBA_CACHE_DIR=warm)
            out = subprocess.run([sys.executable, "-c", FIRST], env=e, check=True,
                                 capture_output=True, text=True).stdout
            rows.append(("warm", [float(x) for x in out.split()]))
    l1 = load()
    print(f"### first call in a fresh process ({l0} before, {l1} after)\n")
    print("| numba cache | import dualarm | import numba | import the JIT kernels | "
          "first serial batch | first parallel batch |")
    print("|---|---:|---:|---:|---:|---:|")
    for kind, v in rows:
        print(f"| {kind} | " + " | ".join(f"{x:.2f} s" for x in v) + " |")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=("single", "batch", "first", "all"), default="all")
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args()
    print(f"`python benchmarks/profile_distance.py --part {a.part} --rounds {a.rounds}`; "
          f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {os.cpu_count()} CPUs\n")
    if a.part in ("single", "all"):
        single(a.rounds)
    if a.part in ("batch", "all"):
        batch(a.rounds)
    if a.part in ("first", "all"):
        first(a.rounds)


if __name__ == "__main__":
    main()
