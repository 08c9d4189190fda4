"""The engine's bytes: a recorded sequence of datagrams gives exactly the recorded answers
and log records.

Each scenario feeds one deterministic sequence of datagrams (fixed keys, seeded faults:
a corrupted tag, duplicates, an old seq, NaN and out-of-limit angles, a stall that makes
watchdog ticks, an arm's restart, velocities, the elements flag) through
:class:`dualarm.service.engine.Engine` at explicit arrival times, the way the server's
loop does (every datagram, then the watchdog). Per datagram or watchdog call it hashes
what came out: every answer's bytes and address, the tick's binary log record
(:func:`dualarm.service.logrow.pack_row`) and the tick's result. The hashes are compared
with ``tests/service/data/engine_golden.json``; the engine's counters at the end too.

To write the file again (only when the bytes are meant to change):
``python tests/service/test_engine_golden.py --write``.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from dualarm.geometry.presets import preset, preset_links
from dualarm.service import protocol as P
from dualarm.service.engine import Engine
from dualarm.service.logrow import pack_row

GOLDEN = Path(__file__).resolve().parent / "data" / "engine_golden.json"
KEYS = P.ArmKeys(bytes(range(32)), bytes(range(100, 132)), status=bytes(range(50, 82)))
MS = 1_000_000
HOLD = 0.02  # s, the fault hold (shorter than the commands' so that holds end in the run)
# a path from the zero pose to one past df (the load test's), both arms
_QL = np.array([1.31, 1.28, 0.33, -0.8, -0.02, 1.35, 0.0])
_QR = np.array([-0.92, -0.13, 1.03, -0.92, -1.15, -0.35, 1.28])

#: name -> (preset, policy, protocol, fault hold s, velocities, ask for the elements)
SCENARIOS = {
    "covered-paper-v2": ("iiwa7-covered", "paper", 2, HOLD, False, False),
    "covered-combined-v2": ("iiwa7-covered", "combined", 2, HOLD, True, True),
    "covered-paper-v1": ("iiwa7-covered", "paper", 1, 0.0, False, False),
    "links-repulsion-v2": ("iiwa7-links", "repulsion", 2, HOLD, True, True),
}
N = 700  # joint states per scenario (both arms)


def _pose(arm: str, k: int, reach: float) -> list[float]:
    s = reach * (0.5 - 0.5 * math.cos(2 * math.pi * k / 400.0))
    return ((_QL if arm == "left" else _QR) * s).tolist()


def datagrams(name: str):
    """The scenario's sequence: (kind, data or None, arrival ns, address); kind "dg" is a
    datagram, "timer" a watchdog call at that instant."""
    _pre, _pol, version, _hold, velo, want = SCENARIOS[name]
    rng = np.random.default_rng(20261217)
    key = KEYS if version == 2 else None
    seq = {"left": 0, "right": 0}
    epoch = {"left": 11, "right": 22}
    last = {}
    out = []
    t = 5 * MS
    for k in range(N):
        arm = "left" if k % 2 == 0 else "right"
        t += MS + int(rng.integers(-100_000, 100_000))
        if arm == "right" and k < 12:
            continue                                   # the right arm starts late
        if arm == "right" and 300 <= k < 340:
            out.append(("timer", None, t, None))       # a stall: watchdog ticks
            continue
        if arm == "left" and k == 500:
            epoch["left"] += 1                         # the left controller restarts
            seq["left"] = 0
        seq[arm] += 1
        q = _pose(arm, k, 1.25)
        if k in (101, 203):
            q[2] = math.nan
        if k in (150, 402):
            q[0] = 3.5                                 # beyond the joint limit
        qdot = None
        if velo:
            qdot = (np.asarray(_pose(arm, k + 1, 1.25)) - np.asarray(_pose(arm, k, 1.25))
                    ) / 1e-3
            qdot = qdot.tolist()
        data = P.encode_joint_state(arm=arm, seq=seq[arm], epoch=epoch[arm], t=t / 1e9 - 0.003,
                                    q=q, qdot=qdot, key=key,
                                    want_elements=want and k % 3 != 0)
        addr = ("127.0.0.1", 40000 + (arm == "right"))
        if k in (77, 78, 611):                         # a byte changed on the way
            b = bytearray(data)
            b[int(rng.integers(len(b)))] ^= 0x5A
            out.append(("dg", bytes(b), t, addr))
        else:
            out.append(("dg", data, t, addr))
        if k in (120, 121, 450):                       # a duplicate
            out.append(("dg", data, t + 20_000, addr))
        if k == 260 and arm in last:                   # an old one, late
            out.append(("dg", last[arm], t + 30_000, addr))
        if k in (200, 201):                            # garbage
            out.append(("dg", bytes(rng.integers(0, 256, 160, dtype=np.uint8)), t + 10, addr))
        last[arm] = data
        out.append(("timer", None, t + 40_000, None))
    for j in range(12):                                # both arms stop: the watchdog
        out.append(("timer", None, t + (j + 1) * 3 * MS, None))
    return out


def _result_text(res) -> str:
    return repr(tuple(res))


def run(name: str) -> dict:
    """Feed the scenario through a fresh Engine; per call a hash of what came out."""
    pre, pol, version, hold, _velo, _want = SCENARIOS[name]
    system = preset(pre).system
    if system.model == "per-link":
        # the golden file was recorded with every moving link pair checked (the preset
        # leaves out its shoulder pairs, proven beyond df) and the meshes' fit alone (the
        # preset adds the handle on top): the same system here, so the file stays a
        # regression test of the kernel
        fitted = preset_links(pre)
        system = system.replace(skip_pairs=(), links=(fitted, fitted))
    eng = Engine(system, pol, timeout=0.005, idle=1.0, epoch=4242,
                 keys=KEYS if version == 2 else None, t0_ns=1 * MS, fault_hold=hold)
    hashes = []
    for kind, data, t, addr in datagrams(name):
        out = eng.on_datagram(data, t, addr) if kind == "dg" else eng.on_timer(t)
        if out is None:
            hashes.append("-")
            continue
        h = hashlib.sha256()
        for a, d in out.answers:
            h.update(repr(a).encode())
            h.update(d)
        h.update(pack_row(out.row, -1))
        h.update(pack_row(out.row, 123_456))
        h.update(_result_text(out.result).encode())
        h.update(repr((out.trigger, out.tick, out.threshold, out.force_left,
                       out.force_right)).encode())
        hashes.append(h.hexdigest()[:16])
    counts = eng.counts()
    counts.pop("latency_us")
    counts["answers"] = eng.answers_sent()
    return {"ticks": hashes, "counts": json.loads(json.dumps(counts))}


def _golden() -> dict:
    if not GOLDEN.exists():
        pytest.skip(f"golden file absent: {GOLDEN}")
    return json.loads(GOLDEN.read_text(encoding="utf-8"))


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_a_recorded_sequence_gives_the_recorded_answers_and_log_records(name):
    want = _golden()[name]
    got = run(name)
    assert len(got["ticks"]) == len(want["ticks"])
    bad = [i for i, (a, b) in enumerate(zip(got["ticks"], want["ticks"], strict=True))
           if a != b]
    assert not bad, f"{len(bad)} calls differ, the first at call {bad[0]}"
    assert got["counts"] == want["counts"]


def test_the_sequences_cover_drops_faults_holds_and_watchdog_ticks():
    want = _golden()
    c = want["covered-paper-v2"]["counts"]
    assert c["drops"]["tag"] and c["drops"]["duplicate"] and c["drops"]["old"]
    assert c["drops"]["limit"] and c["drops"]["nonfinite"]
    assert c["ticks_by_trigger"]["watchdog"] > 0 and c["held_ticks"] > 0
    assert c["states"]["safe"] and c["states"]["detected"] and c["states"]["fault"]
    assert c["restarts"]["left"] == 1
    assert want["covered-paper-v1"]["counts"]["drops"]["crc"]


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit(f"usage: python {Path(__file__).name} --write")
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps({n: run(n) for n in SCENARIOS}, indent=0) + "\n",
                      encoding="utf-8")
    print(f"wrote {GOLDEN}")
