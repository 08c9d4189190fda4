"""The compiled policy loop (numba): the features, :func:`policy_kernel`, and the calls the
monitor makes with plain arrays and numbers (:func:`policy_step`, :func:`policy_run`,
:func:`time_check`), which are also compiled ahead of time (:mod:`dualarm._aot`).

Importing this module imports numba: :mod:`dualarm.monitor.policy` reaches these calls
through ``dualarm._aot.policy_kernels()``, which is the ahead-of-time module when it matches
the installed sources.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dualarm.monitor._layout import (
    CARRY_DTYPE,
    PARAMS_DTYPE,
)
from dualarm.monitor._layout import DETECTED as _DETECTED
from dualarm.monitor._layout import FAULT as _FAULT
from dualarm.monitor._layout import LIMIT_LEFT as _LIMIT_LEFT
from dualarm.monitor._layout import LIMIT_RIGHT as _LIMIT_RIGHT
from dualarm.monitor._layout import SAFE as _SAFE
from dualarm.monitor._layout import STOP as _STOP


# -- the features, one compiled helper each -----------------------------------------------------
@njit(cache=True, error_model="numpy")
def _speed_threshold(p, vc):
    """speed-aware: df + T_r v + v^2 / (2 a) + C with v = max(vc, 0), m."""
    v = max(vc, 0.0)
    return p.df + p.reaction_time * v + v * v / (2.0 * p.brake_decel) + p.margin


@njit(cache=True, error_model="numpy")
def _detect(p, detected, c, dfe):
    """paper / hysteresis: detected after this tick."""
    if p.hysteresis and detected:
        return not (c > dfe + p.band)
    return c < dfe


@njit(cache=True, error_model="numpy")
def _smooth_target(p, c, dfe):
    """smooth: smoothstep from dfe + width (k_safe) to dfe (k_stiff), N/m."""
    x = (dfe + p.width - c) / p.width
    if x <= 0.0:
        return p.k_safe
    if x >= 1.0:
        return p.k_stiff
    # x just below 1 can round the smoothstep one ulp above k_stiff: never command more
    return min(p.k_safe + (p.k_stiff - p.k_safe) * x * x * (3.0 - 2.0 * x), p.k_stiff)


@njit(cache=True, error_model="numpy")
def _ramp(p, target, k_prev, h):
    """smooth: the commanded stiffness follows the target at most ``rate`` N/m/s."""
    step = p.rate * h
    if target > k_prev + step:
        return k_prev + step
    if target < k_prev - step:
        return k_prev - step
    return target


@njit(cache=True, error_model="numpy")
def _stop_timer(p, t_stop, vc, c, saturated, h):
    """stop: time in the protective stop after this tick, s (NaN: not stopped)."""
    falling = vc > p.stop_speed
    if math.isfinite(t_stop):
        t_stop += h
        if t_stop >= p.hold_time and not falling:
            t_stop = math.nan
    elif falling and (c < p.stop_distance or saturated):
        t_stop = 0.0
    return t_stop


@njit(cache=True, error_model="numpy")
def _repulsion_target(p, c, vc, ux, uy, uz):
    """repulsion: the target force on the left arm along u, N."""
    x = (p.rep_distance - c) / (p.rep_distance - p.rep_full)
    if x > 0.0:
        s = 1.0 if x >= 1.0 else x * x * (3.0 - 2.0 * x)
        mag = s * (p.rep_force + p.rep_damping * vc)
        mag = min(max(mag, 0.0), p.rep_force)
        return mag * ux, mag * uy, mag * uz
    return 0.0, 0.0, 0.0


@njit(cache=True, error_model="numpy")
def _fault_hold(p, in_fault, t_hold, h):
    """The fault hold on a tick without a fault: (held, s since the fault cleared or NaN)."""
    t = 0.0 if in_fault else t_hold + h
    if t < p.fault_hold:
        return True, t
    return False, math.nan


@njit(cache=True, error_model="numpy")
def _judge(p, detected, t_stop, c, dfe, vc, saturated, h):
    """A tick whose input is judged (no fault, not held): (state, detected, target K N/m,
    time in the protective stop s or NaN)."""
    detected = _detect(p, detected, c, dfe)
    state = _DETECTED if detected else _SAFE
    if p.smooth:
        target = _smooth_target(p, c, dfe)
    else:
        target = p.k_stiff if detected else p.k_safe
    if p.stop:
        t_stop = _stop_timer(p, t_stop, vc, c, saturated, h)
        if math.isfinite(t_stop):
            state = _STOP
            detected = True
            target = p.k_stiff
    return state, detected, target, t_stop


@njit(cache=True, error_model="numpy")
def _closing_speed(vq, dc_prev, c, h):
    """Closing speed of the closest pair, m/s (> 0 when approaching): from the joint
    velocities when known, else the rate of fall of dc, else 0."""
    if math.isfinite(vq):
        return vq
    if math.isfinite(dc_prev) and h > 0.0:
        return (dc_prev - c) / h
    return 0.0


@njit(cache=True, error_model="numpy")
def _follow_force(p, fx, fy, fz, tx, ty, tz, h):
    """The repulsion force moves toward its target at most rep_rate N/s: the new force, N."""
    ex = tx - fx
    ey = ty - fy
    ez = tz - fz
    e = math.sqrt(ex * ex + ey * ey + ez * ez)
    lim = p.rep_rate * h
    if e > lim:
        sc = lim / e
        ex *= sc
        ey *= sc
        ez *= sc
    return fx + ex, fy + ey, fz + ez


@njit(cache=True, error_model="numpy")
def policy_kernel(p, dt, dc, fault, vq, sat, u, carry, state_out, k_out, f_out, df_out,
                  fault_out, held_out):
    """Run the policy over n ticks (one compiled loop for step and run).

    p: a record of PARAMS_DTYPE (StiffnessPolicy.params); dt, dc: (n,) s, m; fault: (n,)
    int fault code (0 = none); vq: (n,) closing speed of the closest pair from the joint
    velocities, m/s (NaN: unknown, then the rate of fall of dc is used); dc, vq and u are
    used on a tick without fault and on a joint-limit fault (fault code limit_left /
    limit_right: the geometry is known), ignored on any other fault; sat: (n,) int, 1 = a
    torque limit saturated; u: (n, 3) unit witness direction left point - right point
    (NaN: unknown); carry: (1,) array of CARRY_DTYPE, updated in place. Writes state_out
    (n,) int (index into STATES), k_out (n,) N/m, f_out (n, 3) N (repulsion on the left
    arm; the right arm gets -f), df_out (n,) m (threshold in effect), fault_out (n,) int
    (the reported fault code: the input's, or the held fault's during the fault hold) and
    held_out (n,) bool (the tick is in the fault hold).
    """
    cr = carry[0]
    detected = cr.detected
    k_prev = cr.stiffness
    dc_prev = cr.dc_prev
    fx = cr.force_x
    fy = cr.force_y
    fz = cr.force_z
    t_stop = cr.t_stop
    in_fault = cr.in_fault
    t_hold = cr.t_hold
    held_fault = cr.held_fault
    for i in range(dc.shape[0]):
        c = dc[i]
        h = max(dt[i], 0.0)
        ok = fault[i] == 0 and math.isfinite(c)
        # the geometry is known: no fault, or a joint-limit fault (the angles are finite,
        # the kernel still computed dc and the witness points)
        geo = math.isfinite(c) and (ok or fault[i] == _LIMIT_LEFT or fault[i] == _LIMIT_RIGHT)
        vc = _closing_speed(vq[i], dc_prev, c, h) if geo else 0.0
        dfe = _speed_threshold(p, vc) if p.speed_aware else p.df
        df_out[i] = dfe
        held = False
        if ok and (in_fault or math.isfinite(t_hold)):
            held, t_hold = _fault_hold(p, in_fault, t_hold, h)
            in_fault = False
        fault_out[i] = fault[i]
        if not ok:
            state_out[i] = _FAULT
            detected = True  # after a fault, release only by the normal rule
            t_stop = math.nan
            target = p.k_stiff
            in_fault = True
            t_hold = math.nan
            held_fault = fault[i]
        elif held:  # the fault hold: the fault state, stiff, the held fault's reason
            state_out[i] = _FAULT
            fault_out[i] = held_fault
            detected = True
            t_stop = math.nan
            target = p.k_stiff
        else:
            state_out[i], detected, target, t_stop = _judge(p, detected, t_stop, c, dfe, vc,
                                                            sat[i] != 0, h)
        held_out[i] = held
        # repulsion: whenever the geometry is known, also during a joint-limit fault and
        # the fault hold (the state stays "fault", never "safe")
        tx = 0.0
        ty = 0.0
        tz = 0.0
        if p.repulsion and geo and math.isfinite(u[i, 0]) and math.isfinite(u[i, 1]) \
                and math.isfinite(u[i, 2]):
            tx, ty, tz = _repulsion_target(p, c, vc, u[i, 0], u[i, 1], u[i, 2])
        if p.smooth and math.isfinite(k_prev) and state_out[i] != _FAULT:
            target = _ramp(p, target, k_prev, h)
        k_out[i] = target
        k_prev = target
        # the repulsion force follows its target at most rep_rate N/s (from zero)
        fx, fy, fz = _follow_force(p, fx, fy, fz, tx, ty, tz, h)
        f_out[i, 0] = fx
        f_out[i, 1] = fy
        f_out[i, 2] = fz
        dc_prev = c if geo else math.nan
    cr.detected = detected
    cr.stiffness = k_prev
    cr.dc_prev = dc_prev
    cr.force_x = fx
    cr.force_y = fy
    cr.force_z = fz
    cr.t_stop = t_stop
    cr.in_fault = in_fault
    cr.t_hold = t_hold
    cr.held_fault = held_fault


@njit(cache=True, error_model="numpy")
def policy_step(p_bytes, carry_bytes, work_f, work_i, dt, dc, fault, vq, saturated, ux, uy,
                uz):
    """One tick of :func:`policy_kernel` (the monitor's step): the same compiled loop on one
    tick, its inputs as numbers and its outputs returned, without allocating arrays.

    p_bytes: the params record as bytes (:func:`record_bytes` of
    :meth:`StiffnessPolicy.params`); carry_bytes: the carry's bytes (:func:`record_bytes`
    of :func:`new_carry`, a view: the carry is updated in place); work_f, work_i:
    :func:`new_step_work`; dt s, dc m, fault (int code), vq m/s (closing speed, NaN:
    unknown), saturated (int, 1: a torque limit saturated), ux, uy, uz (unit witness
    direction, NaN: unknown), as :func:`policy_kernel` takes them for one tick.

    Returns (state code, stiffness N/m, force x, y, z N on the left arm, threshold m,
    reported fault code, held).
    """
    p = p_bytes.view(PARAMS_DTYPE)[0]
    carry = carry_bytes.view(CARRY_DTYPE)
    w = work_f
    wi = work_i
    w[0] = dt
    w[1] = dc
    w[2] = vq
    w[3] = ux
    w[4] = uy
    w[5] = uz
    wi[0] = fault
    wi[1] = saturated
    held = np.empty(1, dtype=np.bool_)
    policy_kernel(p, w[0:1], w[1:2], wi[0:1], w[2:3], wi[1:2], w[3:6].reshape((1, 3)), carry,
                  wi[2:3], w[6:7], w[7:10].reshape((1, 3)), w[10:11], wi[3:4], held)
    return wi[2], w[6], w[7], w[8], w[9], w[10], wi[3], held[0]


@njit(cache=True, error_model="numpy", nogil=True)
def policy_run(p_bytes, carry_bytes, dt, dc, fault, vq, sat, u, state_out, k_out, f_out,
               df_out, fault_out, held_out):
    """:func:`policy_kernel` over n ticks with the records as bytes (as :func:`policy_step`
    takes them: the params record's bytes, the carry's bytes, a view updated in place);
    the arrays as :func:`policy_kernel` takes them, contiguous."""
    policy_kernel(p_bytes.view(PARAMS_DTYPE)[0], dt, dc, fault, vq, sat, u,
                  carry_bytes.view(CARRY_DTYPE), state_out, k_out, f_out, df_out, fault_out,
                  held_out)


@njit(cache=True, error_model="numpy")
def time_check(t, last, bad, dt):
    """Time faults and steps over a recording, continuing from the last good time `last`.

    bad[i]: t[i] is not finite or not after the last good time; dt[i]: t[i] - last good
    time (0 for a bad time or the first tick). Returns the new last good time.
    """
    for i in range(t.shape[0]):
        ti = t[i]
        if not math.isfinite(ti) or (math.isfinite(last) and ti <= last):
            bad[i] = True
            dt[i] = 0.0
        else:
            bad[i] = False
            dt[i] = ti - last if math.isfinite(last) else 0.0
            last = ti
    return last
