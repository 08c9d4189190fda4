"""The engine's fast paths give the results of the general functions they stand for.

decode_joint_state = decode(accept=(JointState,)), pack_state_commands = two
pack_state_command, CollisionMonitor.step_arrays = step, the precomputed HMAC key pads =
hmac.new, the receiver's unrolled limit check = the limits, on random and mutated inputs.
"""

from __future__ import annotations

import hmac
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dualarm.distance.system import DualArmSystem
from dualarm.monitor import CollisionMonitor, StiffnessPolicy
from dualarm.names import FAULTS, STATES
from dualarm.service import protocol as P
from dualarm.service import wire

SYSTEM = DualArmSystem.paper()
KEYS = P.ArmKeys(bytes(range(32)), bytes(range(100, 132)))
FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])

_angles = st.lists(st.floats(-3.2, 3.2), min_size=7, max_size=7)
_joint_state = st.builds(
    lambda arm, seq, epoch, t, q, v, el: dict(arm=arm, seq=seq, epoch=epoch, t=t, q=q,
                                              qdot=v, want_elements=el),
    st.sampled_from(["left", "right"]), st.integers(0, 2**64 - 1), st.integers(0, 2**32 - 1),
    st.floats(-1e9, 1e9), _angles, st.none() | _angles, st.booleans())


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN, tuples element by element, types too."""
    if isinstance(a, tuple) and isinstance(b, tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    return type(a) is type(b) and a == b


# -- the tag --------------------------------------------------------------------------------
@FUZZ
@given(st.binary(min_size=1, max_size=130), st.binary(max_size=400))
def test_tag_from_precomputed_key_pads_equals_hmac_new(key, msg):
    want = hmac.new(key, msg, "sha256").digest()[:P.TAG_SIZE]
    assert wire.tag(key, msg) == want
    assert wire.tag(key, memoryview(msg)) == want   # again: from the cached pads


# -- decode_joint_state ---------------------------------------------------------------------
def _retag(b: bytearray, keys) -> bytes:
    """Seal ``b`` again with the key its arm byte names (a change that the tag accepts)."""
    arm = b[6]
    key = keys.left if arm == 0 else keys.right if arm == 1 else keys.left
    b[-P.TAG_SIZE:] = hmac.digest(key, bytes(b[:-P.TAG_SIZE]), "sha256")[:P.TAG_SIZE]
    return bytes(b)


def _check_decode(data: bytes, keys) -> None:
    want = P.decode(data, accept=(P.MSG_JOINT_STATE,), keys=keys)
    got = P.decode_joint_state(data, keys=keys)
    assert _same(got, want) if isinstance(want, tuple) else got == want


@FUZZ
@given(_joint_state, st.integers(0, 159), st.integers(0, 255),
       st.sampled_from(["keep", "flip", "flip+retag", "cut", "grow", "wrong key"]))
def test_decode_joint_state_equals_decode_on_mutated_datagrams(kw, pos, value, how):
    data = bytearray(P.encode_joint_state(**kw, key=KEYS))
    if how.startswith("flip"):
        data[pos] = value
        if how == "flip+retag" and pos < len(data) - P.TAG_SIZE:
            data = bytearray(_retag(data, KEYS))
    elif how == "cut":
        data = data[:pos]
    elif how == "grow":
        data += bytes([value]) * (1 + pos % 5)
    keys = P.ArmKeys(KEYS.right, KEYS.left) if how == "wrong key" else KEYS
    for k in (keys, keys.only("left"), keys.only("right"), None):
        _check_decode(bytes(data), k)


@FUZZ
@given(_joint_state, st.sampled_from([math.nan, math.inf, -math.inf]),
       st.integers(0, 14), st.integers(0, 3), st.integers(0, 255))
def test_decode_joint_state_equals_decode_on_bad_fields_with_a_valid_tag(kw, bad, field,
                                                                       flags, reserved):
    """Non-finite t, q or qdot, unknown flags, a reserved field: the checks after the tag."""
    data = bytearray(P.encode_joint_state(**kw, key=KEYS))
    off = 24 if field == 0 else 32 + 8 * (field - 1)        # t, then q[7] and qdot[7]
    data[off:off + 8] = np.float64(bad).tobytes()
    _check_decode(_retag(bytearray(data), KEYS), KEYS)
    data = bytearray(P.encode_joint_state(**kw, key=KEYS))
    data[7] = flags << (field % 7)
    data[20] = reserved if field % 2 else 0
    data[6] = field % 3                                      # arm 2: no key
    _check_decode(_retag(data, KEYS), KEYS)


@FUZZ
@given(st.binary(max_size=200))
def test_decode_joint_state_equals_decode_on_random_bytes(data):
    for k in (KEYS, None):
        _check_decode(data, k)
        _check_decode(b"DARM\x02\x01" + data[:154].ljust(154, b"\0"), k)


# -- the receiver's limits ------------------------------------------------------------------
@FUZZ
@given(st.sampled_from(["left", "right"]), st.integers(0, 6), st.floats(-0.01, 0.01))
def test_receiver_limit_check_equals_the_limits(arm, joint, delta):
    lo = np.stack([SYSTEM.left.lower, SYSTEM.right.lower])
    up = np.stack([SYSTEM.left.upper, SYSTEM.right.upper])
    k = 0 if arm == "left" else 1
    for edge in (lo, up):
        q = ((lo[k] + up[k]) / 2).tolist()
        q[joint] = float(edge[k, joint]) + delta
        rc = P.JointStateReceiver.for_system(SYSTEM, keys=KEYS, tol=0.0)
        out = rc.accept(P.encode_joint_state(arm=arm, seq=1, epoch=1, t=0.0, q=q, key=KEYS))
        inside = bool(np.all(lo[k] <= q) and np.all(np.asarray(q) <= up[k]))
        assert isinstance(out, P.JointState) == inside
        assert rc.drops["limit"] == (0 if inside else 1)


# -- pack_state_commands ----------------------------------------------------------------------
_f = st.floats(allow_nan=True, allow_infinity=False, width=64)
_force = st.tuples(_f, _f, _f)
_verdict = st.builds(
    P.TickVerdict, st.integers(0, 2**32 - 1), st.floats(0, 1e6), _f, _f, _f, _f, _f,
    st.integers(0, 2**64 - 1), st.integers(0, 2**64 - 1), st.integers(0, 2**64 - 1),
    st.tuples(st.integers(-1, 3), st.integers(-1, 3)), st.sampled_from(P.WIRE_STATES),
    st.sampled_from(FAULTS), st.sampled_from(P.TRIGGERS), _force, _force)
_elements = st.none() | st.tuples(st.integers(-1, 127), st.integers(-1, 127))


@FUZZ
@given(_verdict, st.integers(0, 2**64 - 1), st.integers(0, 2**64 - 1), _f, _f,
       st.sampled_from(["both", "none", "left", "right"]), _elements, _elements)
def test_pack_state_commands_equals_two_pack_state_command(v, seq_l, seq_r, te_l, te_r,
                                                            keyed, el_l, el_r):
    k_l = KEYS.left if keyed in ("both", "left") else None
    k_r = KEYS.right if keyed in ("both", "right") else None
    got = P.pack_state_commands(v, seq_l, te_l, k_l, el_l, seq_r, te_r, k_r, el_r)
    assert got == (P.pack_state_command(v, 0, seq_l, te_l, k_l, el_l),
                   P.pack_state_command(v, 1, seq_r, te_r, k_r, el_r))


# -- CollisionMonitor.step_arrays -----------------------------------------------------------
def _tick_inputs(rng, n):
    """n ticks: angles mostly in the limits, some beyond, some NaN/inf; repeated or
    backwards times; upstream faults."""
    lo = np.stack([SYSTEM.left.lower, SYSTEM.right.lower])
    up = np.stack([SYSTEM.left.upper, SYSTEM.right.upper])
    t = 0.0
    for _ in range(n):
        q = rng.uniform(lo, up)
        r = rng.random()
        if r < 0.04:
            q[rng.integers(2), rng.integers(7)] = rng.choice([np.nan, np.inf, -np.inf])
        elif r < 0.08:
            k, j = rng.integers(2), rng.integers(7)
            q[k, j] = rng.choice([lo[k, j], up[k, j]]) + rng.choice([-0.1, 0.1])
        t += rng.choice([1e-3] * 20 + [0.0, -1e-3, 0.3])
        fault = rng.choice([""] * 40 + ["stale_left", "missing_right", "stale_right"])
        yield float(t), q[0].copy(), q[1].copy(), str(fault)


@pytest.mark.parametrize("policy", ["paper", "hysteresis", "repulsion", "combined"])
def test_step_arrays_equals_step(policy):
    rng = np.random.default_rng(18)
    pol = StiffnessPolicy(kind=policy)
    a = CollisionMonitor(SYSTEM, pol, fault_hold=0.01)
    b = CollisionMonitor(SYSTEM, pol, fault_hold=0.01)
    seen = set()
    for t, ql, qr, fault in _tick_inputs(rng, 600):
        ra = a.step_arrays(t, ql, qr, fault)
        rb = b.step(t, ql, qr, fault=fault)
        assert _same(ra, rb), (ra, rb)
        seen.add((ra.state, ra.fault, ra.held))
    states = {s for s, _f, _h in seen}
    assert "fault" in states and states & {"safe", "detected"} and states <= set(STATES)
    assert any(h for _s, _f, h in seen) and any(f == "time" for _s, f, _h in seen)


@pytest.mark.parametrize("q", [None, [0.0] * 7, np.zeros(7, dtype=np.int64), np.zeros(6),
                               np.zeros((1, 7)), np.zeros(7, dtype=np.float32), "abc",
                               np.full(7, np.nan)])
@pytest.mark.parametrize("t", [0.5, 1, math.nan, "x"])
def test_step_arrays_equals_step_on_any_argument(q, t):
    a, b = CollisionMonitor(SYSTEM, "paper"), CollisionMonitor(SYSTEM, "paper")
    for qq in ((q, np.zeros(7)), (np.zeros(7), q)):
        ra, rb = a.step_arrays(t, *qq, "stale_left"), b.step(t, *qq, fault="stale_left")
        assert _same(ra, rb) and not ra.safe
        ra, rb = a.step_arrays(t, *qq), b.step(t, *qq)
        assert _same(ra, rb)


def test_step_arrays_never_raises_on_an_unknown_fault_name():
    m = CollisionMonitor(SYSTEM, "paper")
    r = m.step_arrays(0.1, np.zeros(7), np.zeros(7), "no such fault")
    assert r.state == "fault" and r.fault == "internal" and not r.safe
