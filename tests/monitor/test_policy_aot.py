"""The policy loop and the CSV formatter compiled ahead of time (dualarm._kernels_aot) against
numba's JIT ones: the same bits for every policy over recordings with faults, saturation and
unknown speeds, tick by tick and over a recording, the same CSV bytes; and a replay that never
imports numba with them."""

from __future__ import annotations

import importlib
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dualarm
from dualarm import _aot
from dualarm.monitor import _kernels as JIT
from dualarm.monitor.policy import (
    DEFAULT_FAULT_HOLD,
    StiffnessPolicy,
    new_carry,
    new_step_work,
    record_bytes,
    run_policy,
)
from dualarm.names import FAULTS, POLICIES


def _aot_module():
    try:
        mod = importlib.import_module(_aot.MODULE)
    except ImportError as exc:
        return None, f"the ahead-of-time kernel is not built ({exc})"
    if mod.source_hash() != _aot.source_hash():
        return None, "the ahead-of-time kernel was built from other sources: rebuild it"
    return mod, ""


AOT, WHY_NOT = _aot_module()
needs_aot = pytest.mark.skipif(AOT is None, reason=WHY_NOT)


def _recording(rng, n):
    """dt, dc, fault, vq, sat, u of n ticks: dc sweeping through df, a fault now and then
    (a limit fault keeps its geometry), NaN speeds and directions, saturation."""
    t = np.arange(n) * 1e-3
    dc = 0.2 + 0.15 * np.sin(t * 7.0) + rng.normal(0, 0.01, n)
    fault = np.zeros(n, np.int64)
    for k in rng.choice(n, n // 20, replace=False):
        fault[k] = rng.integers(1, len(FAULTS))
    dc[rng.random(n) < 0.01] = np.nan
    vq = rng.normal(0, 0.3, n)
    vq[rng.random(n) < 0.2] = np.nan
    sat = (rng.random(n) < 0.05).astype(np.int64)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u[rng.random(n) < 0.1] = np.nan
    dt = np.full(n, 1e-3)
    dt[rng.random(n) < 0.02] = 0.0
    return dt, dc, fault, vq, sat, u


def _run(fn, params, rec):
    dt, dc, fault, vq, sat, u = rec
    n = dc.shape[0]
    carry = new_carry()
    out = (np.empty(n, np.int64), np.empty(n), np.empty((n, 3)), np.empty(n),
           np.empty(n, np.int64), np.empty(n, np.bool_))
    fn(record_bytes(params), record_bytes(carry), dt, dc, fault, vq, sat, u, *out)
    return out, carry


@needs_aot
@pytest.mark.parametrize("policy", POLICIES)
def test_policy_run_and_step_same_bits_as_jit(policy):
    params = StiffnessPolicy(kind=policy).params(0.2, fault_hold=DEFAULT_FAULT_HOLD)
    rec = _recording(np.random.default_rng(POLICIES.index(policy)), 3000)
    (a, ca), (j, cj) = _run(AOT.policy_run, params, rec), _run(JIT.policy_run, params, rec)
    for x, y in zip(a, j, strict=True):
        assert x.tobytes() == y.tobytes()
    assert ca.tobytes() == cj.tobytes()
    # tick by tick: the same as the recording, through either build
    dt, dc, fault, vq, sat, u = rec
    for fn in (AOT.policy_step, JIT.policy_step):
        carry = new_carry()
        pb, cb = record_bytes(params), record_bytes(carry)
        wf, wi = new_step_work()
        for i in range(dc.shape[0]):
            st, k, fx, fy, fz, df, fo, held = fn(pb, cb, wf, wi, float(dt[i]), float(dc[i]),
                                                 int(fault[i]), float(vq[i]), int(sat[i]),
                                                 *map(float, u[i]))
            got = (st, k, fx, fy, fz, df, fo, held)
            want = (a[0][i], a[1][i], *a[2][i], a[3][i], a[4][i], a[5][i])
            assert all(g == w or (math.isnan(g) and math.isnan(w))
                       for g, w in zip(got, want, strict=True)), (i, got, want)
        assert carry.tobytes() == ca.tobytes()


@needs_aot
def test_time_check_same_bits_as_jit():
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.exponential(1e-3, 2000))
    t[rng.random(2000) < 0.05] = np.nan
    t[rng.integers(0, 2000, 40)] -= 0.01   # steps back
    t[7] = np.inf
    results = []
    for fn in (AOT.time_check, JIT.time_check):
        bad, dt = np.empty(2000, np.bool_), np.empty(2000)
        last = fn(t, math.nan, bad, dt)
        results.append((last, bad.tobytes(), dt.tobytes()))
    assert results[0] == results[1]


def test_run_policy_refuses_what_the_compiled_loop_cannot_read():
    params = StiffnessPolicy().params(0.2)
    dc = np.full(4, 0.3)
    with pytest.raises(ValueError, match="shape"):
        run_policy(params, np.full(3, 1e-3), dc, np.zeros(4, np.int64))
    with pytest.raises(ValueError, match="shape"):
        run_policy(params, np.full(4, 1e-3), dc, np.zeros(4, np.int64), u=np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"record of StiffnessPolicy\.params"):
        run_policy(np.zeros(3), np.full(4, 1e-3), dc, np.zeros(4, np.int64))
    with pytest.raises(ValueError, match="new_carry"):
        run_policy(params, np.full(4, 1e-3), dc, np.zeros(4, np.int64), carry=np.zeros(1))
    out = run_policy(params, np.full(4, 1e-3), dc, np.zeros(4, np.int64))
    assert out.stiffness.tolist() == [100.0] * 4


REPLAY = ("import sys\nfrom dualarm.cli import main\n"
          "code = main(['replay', sys.argv[1], '--out', sys.argv[2], '--format', sys.argv[3], "
          "*sys.argv[4:]])\n"
          "print(code, 'numba' in sys.modules)\n")


@needs_aot
@pytest.mark.parametrize(("fmt", "system"), [
    ("csv", ("--no-figures",)), ("parquet", ("--no-figures",)),
    ("csv", ("--no-figures", "--preset", "iiwa7-links")),
    ("csv", ()),  # the figures too (the 3D one draws the closest pair's witness points)
])
def test_a_replay_never_imports_numba_with_it(tmp_path, fmt, system):
    """Nor with a per-link preset, whose left-out shoulder pairs are proven at load (GJK,
    compiled ahead of time), nor with its figures."""
    pytest.importorskip("pyarrow")
    if "--no-figures" not in system:
        pytest.importorskip("matplotlib")
    n = 200
    t = 1.0 + np.arange(n) * 1e-3
    q = np.outer(np.sin(np.linspace(0, 3, n)), [0.3, 0.9, 0.0, -1.2, 0.0, 0.8, 0.0])
    cols = (["t"] + [f"q_left_{i}" for i in range(1, 8)]
            + [f"q_right_{i}" for i in range(1, 8)])
    rows = [",".join(f"{v:.6f}" for v in (t[k], *q[k], *q[k])) for k in range(n)]
    log = tmp_path / "joints.csv"
    log.write_text(",".join(cols) + "\n" + "\n".join(rows) + "\n")
    env = {k: v for k, v in os.environ.items() if k != _aot.ENV}
    env["PYTHONPATH"] = str(Path(dualarm.__file__).resolve().parents[1])
    p = subprocess.run([sys.executable, "-c", REPLAY, str(log), str(tmp_path / "out"), fmt,
                        *system],
                       capture_output=True, text=True, env=env, timeout=120, check=False)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[-2:] == ["0", "False"], (p.stdout, p.stderr)


@needs_aot
def test_csv_formatter_same_bytes_as_jit():
    from dualarm.logs import _format
    from dualarm.logs.csv import _vocabulary
    from dualarm.logs.schema import decimals

    rng = np.random.default_rng(11)
    n, k = 500, 6
    num = rng.normal(0, 10.0, (n, k)) * 10.0 ** rng.integers(-8, 8, (n, k))
    num[rng.random((n, k)) < 0.05] = np.nan
    num[0, :3] = (np.inf, -np.inf, -0.0)
    num[1, :3] = (1e300, -5e-324, 0.5)
    kind = np.array([0, 0, 1, 0, 0, 1, 0, 0], np.int64)
    index = np.array([0, 1, 0, 2, 3, 1, 4, 5], np.int64)
    dec = np.array([decimals(c)[0] for c in ("t", "d", "pair", "dc", "q_left_1", "state",
                                               "x", "y")], np.int64)
    trim = np.array([0, 0, 0, 1, 0, 0, 1, 0], np.int64)
    words = [[b"AB-A'B'", b"DE-D'E'"], [b"safe", b"detected", b"fault"]]
    codes = np.stack([rng.integers(0, 2, n), rng.integers(0, 3, n)], axis=1)
    vocab, spans, offs = _vocabulary(words)
    outs = []
    for fn in (AOT.format_rows, _format.format_rows):
        out = np.zeros(n * 400, np.uint8)
        m = fn(num, kind, index, dec, trim, codes, vocab, spans, offs, out)
        outs.append(out[:m].tobytes())
    assert outs[0] == outs[1] and outs[0].count(b"\n") == n


def test_policy_step_and_time_check_refuse_what_the_compiled_loop_cannot_read():
    from dualarm.monitor.policy import policy_step, time_check, unchecked_policy_step

    params = StiffnessPolicy().params(0.2)
    pb = record_bytes(params)
    wf, wi = new_step_work()
    good = (pb, record_bytes(new_carry()), wf, wi)
    args = (1e-3, 0.15, 0, math.nan, 0, math.nan, math.nan, math.nan)
    want = unchecked_policy_step(pb, record_bytes(new_carry()), *new_step_work(), *args)
    assert policy_step(*good, *args) == want
    bad_cases = [
        ((pb[:-1], *good[1:]), "p_bytes"),
        ((pb.astype(np.int64), *good[1:]), "p_bytes"),
        ((pb, pb, wf, wi), "carry_bytes"),
        ((*good[:2], wf[:5], wi), "work_f"),
        ((*good[:2], wf.astype(np.float32), wi), "work_f"),
        ((*good[:3], wi[::2]), "work_i"),
        ((*good[:2], wf, [0, 0, 0, 0]), "work_i"),
    ]
    for bad, name in bad_cases:
        with pytest.raises(ValueError, match=name):
            policy_step(*bad, *args)
    t = np.array([0.0, 1e-3, 2e-3])
    bad, dt = np.empty(3, np.bool_), np.empty(3)
    assert time_check(t, math.nan, bad, dt) == 2e-3 and not bad.any()
    for args_bad, name in (((t[::2], math.nan, bad[:2], dt[:2]), "`t`"),
                           ((t, math.nan, bad[:2], dt), "bad"),
                           ((t, math.nan, bad, dt.astype(np.float32)), "dt"),
                           ((t.reshape(3, 1), math.nan, bad, dt), "1-d")):
        with pytest.raises(ValueError, match=name):
            time_check(*args_bad)
