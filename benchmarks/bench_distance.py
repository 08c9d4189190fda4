"""Speed and memory of DualArmSystem.min_distance beside Pinocchio + coal, in one run.

Run:  python benchmarks/bench_distance.py   (needs `pip install pin` for the peer)

Prints a Markdown table and writes it to benchmarks/results/distance.md (an existing one
only with ``--overwrite``). Measures:
(a) one configuration through system.min_distance, reading every result field; and through
    the preallocated fast path ``system.distance_query()`` (and with ``skip_checks=True``),
    reading every field of its record;
(b) Pinocchio + coal on the same model (benchmarks/pinocchio_model.py): concatenate q,
    pin.computeDistances, read the closest pair's distance and nearest points; and the bare
    computeDistances call;
(c) a batch of 10^5 random in-limit configurations (best of 5) vs a Python loop of Pinocchio
    over the same configurations;
(d) the paper's sampled method at m = n = 100: time per query and worst error vs exact;
(e) peak memory of the 10^5 batch (tracemalloc: NumPy allocations of the call).
"""

from __future__ import annotations

import os
import platform
import sys
import time
import tracemalloc
from pathlib import Path

import numba
import numpy as np
from _host import cpu_model, save_result  # benchmarks/ is the script's directory

from dualarm import DualArmSystem

HERE = Path(__file__).resolve().parent
N_SINGLE = 20000
N_BATCH = 100_000
N_SAMPLED_BATCH = 2000
SEED = 12345


def import_pinocchio():
    try:
        import pinocchio as pin
    except ModuleNotFoundError:
        sys.exit("bench_distance.py needs Pinocchio + coal as the peer: pip install pin")
    sys.path.insert(0, str(HERE))
    import pinocchio_model

    return pin, pinocchio_model


def latency(fn, args_list, n: int) -> np.ndarray:
    """Per-call latency (s) of fn(*args) over n calls cycling through args_list."""
    k = len(args_list)
    for i in range(min(2000, n)):  # warm-up
        fn(*args_list[i % k])
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        a = args_list[i % k]
        t0 = clock()
        fn(*a)
        out[i] = clock() - t0
    return out * 1e-9


def best_of(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def us(x: float) -> str:
    return f"{x * 1e6:.2f} µs"


def rate(x: float) -> str:
    return f"{x / 1e3:,.0f} k cfg/s" if x < 1e6 else f"{x / 1e6:.2f} M cfg/s"


def main() -> int:
    load0 = os.getloadavg()[0]
    pin, pm = import_pinocchio()
    system = DualArmSystem.paper()
    rng = np.random.default_rng(SEED)
    lo, up = system.left.lower, system.left.upper
    QL = rng.uniform(lo, up, (N_BATCH, 7))
    QR = rng.uniform(lo, up, (N_BATCH, 7))
    model, data, geom, gdata = pm.build(system)

    # -- (a) ours, one configuration ---------------------------------------------------------
    def ours_one(ql, qr):
        res = system.min_distance(ql, qr)
        return res.distance, res.clearance, res.pair, res.left_point, res.right_point

    singles = [(QL[i].copy(), QR[i].copy()) for i in range(1000)]
    t_ours = latency(ours_one, singles, N_SINGLE)

    query = system.distance_query()
    query_fast = system.distance_query(skip_checks=True)

    def query_one(ql, qr):
        r = query.run(ql, qr)
        return r.distance, r.clearance, r.pair, r.left_point, r.right_point

    def query_fast_one(ql, qr):
        r = query_fast.run(ql, qr)
        return r.distance, r.clearance, r.pair, r.left_point, r.right_point

    t_query = latency(query_one, singles, N_SINGLE)
    t_query_fast = latency(query_fast_one, singles, N_SINGLE)

    # -- (b) Pinocchio + coal, one configuration ---------------------------------------------
    results = gdata.distanceResults

    def pin_one(ql, qr):
        q = np.concatenate((ql, qr))
        k = pin.computeDistances(model, data, geom, gdata, q)  # index of the closest pair
        best = results[k]
        return best.min_distance, best.getNearestPoint1(), best.getNearestPoint2()

    Q = np.ascontiguousarray(np.concatenate((QL, QR), axis=1))
    qs = [(Q[i].copy(),) for i in range(1000)]

    def pin_bare(q):
        pin.computeDistances(model, data, geom, gdata, q)

    t_pin = latency(pin_one, singles, N_SINGLE)
    t_pin_bare = latency(pin_bare, qs, N_SINGLE)

    # agreement check on 2000 configurations (the peer computes the same clearance)
    res = system.min_distance(QL[:2000], QR[:2000])
    pin_dc = np.array([pin_one(QL[i], QR[i])[0] for i in range(2000)])
    pos = res.clearance > 0  # coal reports penetration differently
    agree = float(np.abs(pin_dc[pos] - res.clearance[pos]).max())

    # -- (c) batch of 10^5 -------------------------------------------------------------------
    system.min_distance(QL[:5000], QR[:5000])  # compile / warm the parallel path
    t_batch = best_of(lambda: system.min_distance(QL, QR), 5)

    def pin_loop_bare():
        for i in range(N_BATCH):
            pin.computeDistances(model, data, geom, gdata, Q[i])

    def pin_loop_read():
        for i in range(N_BATCH):
            pin_one(QL[i], QR[i])

    t_pin_loop_bare = best_of(pin_loop_bare, 3)
    t_pin_loop_read = best_of(pin_loop_read, 3)

    # -- (d) the sampled method at m = n = 100 -----------------------------------------------
    def sampled_one(ql, qr):
        r = system.min_distance(ql, qr, method="sampled", m=100, n=100)
        return r.distance, r.clearance, r.pair, r.left_point, r.right_point

    t_samp_one = latency(sampled_one, singles, 2000)
    qs_l, qs_r = QL[:N_SAMPLED_BATCH], QR[:N_SAMPLED_BATCH]
    system.min_distance(qs_l[:10], qs_r[:10], method="sampled")
    t_samp_batch = best_of(lambda: system.min_distance(qs_l, qs_r, method="sampled"), 3)
    samp = system.min_distance(qs_l, qs_r, method="sampled", m=100, n=100)
    exact = system.min_distance(qs_l, qs_r)
    samp_err = float((samp.distance - exact.distance).max())
    samp_min = float((samp.distance - exact.distance).min())

    # -- (e) memory of the 10^5 batch --------------------------------------------------------
    tracemalloc.start()
    tracemalloc.reset_peak()
    out = system.min_distance(QL, QR)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    del out
    inputs = QL.nbytes + QR.nbytes

    # -- table -------------------------------------------------------------------------------
    med, p99 = np.median(t_ours), np.percentile(t_ours, 99)
    pmed, pp99 = np.median(t_pin), np.percentile(t_pin, 99)
    bmed, bp99 = np.median(t_pin_bare), np.percentile(t_pin_bare, 99)
    qmed, qp99 = np.median(t_query), np.percentile(t_query, 99)
    fmed, fp99 = np.median(t_query_fast), np.percentile(t_query_fast, 99)
    ours_rate = N_BATCH / t_batch
    pin_rate_bare = N_BATCH / t_pin_loop_bare
    pin_rate_read = N_BATCH / t_pin_loop_read

    def verdict(ok: bool) -> str:
        return "**met**" if ok else "**missed**"

    rows = [
        ("(a) one config, `system.min_distance` + read all fields",
         f"median {us(med)}, p99 {us(p99)}", f"{N_SINGLE} calls"),
        ("(a) one config, `system.distance_query()` + read all fields",
         f"median {us(qmed)}, p99 {us(qp99)}", f"{N_SINGLE} calls"),
        ("(a) one config, `system.distance_query(skip_checks=True)` + read all fields",
         f"median {us(fmed)}, p99 {us(fp99)}", f"{N_SINGLE} calls"),
        ("(b) one config, Pinocchio+coal: concatenate, computeDistances, read min pair",
         f"median {us(pmed)}, p99 {us(pp99)}", f"{N_SINGLE} calls"),
        ("(b) one config, bare `pin.computeDistances`",
         f"median {us(bmed)}, p99 {us(bp99)}", f"{N_SINGLE} calls"),
        ("target: our median <= Pinocchio's (with result read)",
         f"{med * 1e6:.2f} vs {pmed * 1e6:.2f} µs: {verdict(med <= pmed)}",
         f"ratio {pmed / med:.2f}x"),
        ("target: our median <= bare computeDistances",
         f"{med * 1e6:.2f} vs {bmed * 1e6:.2f} µs: {verdict(med <= bmed)}",
         f"ratio {bmed / med:.2f}x"),
        ("target: `distance_query` median <= bare computeDistances",
         f"{qmed * 1e6:.2f} vs {bmed * 1e6:.2f} µs: {verdict(qmed <= bmed)}",
         f"ratio {bmed / qmed:.2f}x; skip_checks {fmed * 1e6:.2f} µs: "
         f"{verdict(fmed <= bmed)}"),
        (f"(c) batch of {N_BATCH:,}, `system.min_distance` (best of 5)",
         rate(ours_rate), f"{t_batch * 1e3:.1f} ms, {numba.get_num_threads()} threads"),
        (f"(c) Pinocchio loop over the same {N_BATCH:,}, bare (best of 3)",
         rate(pin_rate_bare), f"{t_pin_loop_bare:.2f} s"),
        (f"(c) Pinocchio loop over the same {N_BATCH:,}, with result read (best of 3)",
         rate(pin_rate_read), f"{t_pin_loop_read:.2f} s"),
        ("target: batch >= 20x Pinocchio loop (bare)",
         f"{ours_rate / pin_rate_bare:.1f}x: {verdict(ours_rate >= 20 * pin_rate_bare)}", ""),
        ("target: batch >= 20x Pinocchio loop (with result read)",
         f"{ours_rate / pin_rate_read:.1f}x: {verdict(ours_rate >= 20 * pin_rate_read)}", ""),
        ("(d) sampled m=n=100, one config",
         f"median {us(np.median(t_samp_one))}, p99 {us(np.percentile(t_samp_one, 99))}",
         f"{np.median(t_samp_one) / med:.0f}x exact"),
        (f"(d) sampled m=n=100, batch of {N_SAMPLED_BATCH}",
         f"{us(t_samp_batch / N_SAMPLED_BATCH)} per config",
         rate(N_SAMPLED_BATCH / t_samp_batch)),
        (f"(d) sampled m=n=100, worst error vs exact ({N_SAMPLED_BATCH} configs)",
         f"{samp_err * 1e3:.3f} mm (min {samp_min:.1e} m, never below exact)"
         if samp_min >= -1e-12 else f"{samp_err * 1e3:.3f} mm (BELOW exact by {samp_min:.1e})",
         "overestimate only"),
        (f"(e) peak memory of the {N_BATCH:,} batch (tracemalloc)",
         f"{peak / 2**20:.1f} MiB", f"inputs {inputs / 2**20:.1f} MiB; "
         f"{peak / N_BATCH:.0f} B/config"),
        ("check: max abs(coal dc − our dc), 2000 configs with dc > 0", f"{agree:.1e} m", ""),
    ]
    try:
        import coal
        coal_v = getattr(coal, "__version__", "?")
    except ModuleNotFoundError:  # pragma: no cover
        coal_v = "-"
    info = (f"CPU: {cpu_model()}; Python {platform.python_version()}, numpy {np.__version__}, "
            f"numba {numba.__version__}, pin {pin.__version__}, coal {coal_v}; "
            f"numba threads {numba.get_num_threads()}; load average before the run "
            f"{load0:.2f} (other processes share the {os.cpu_count()} cores)")
    lines = ["# Minimum distance benchmark", "",
             "`python benchmarks/bench_distance.py`; system: `DualArmSystem.paper()` "
             "(9 pairs, exact), random in-limit configurations, seed "
             f"{SEED}.", "", info, "",
             "| measurement | result | notes |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    save_result("distance.md", text, overwrite="--overwrite" in sys.argv[1:])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
