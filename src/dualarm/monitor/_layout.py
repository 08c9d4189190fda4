"""The compiled policy loop's records and codes: one layout, read by
:mod:`dualarm.monitor.policy` (numba-free) and compiled into :mod:`dualarm.monitor._kernels`
(and the ahead-of-time module, :mod:`dualarm._aot`)."""

from __future__ import annotations

import numpy as np

from dualarm.names import FAULTS, STATES

#: The policy features, the boolean fields of :data:`PARAMS_DTYPE`.
FEATURE_NAMES = ("hysteresis", "smooth", "speed_aware", "repulsion", "stop")

#: The numeric parameters of :class:`StiffnessPolicy` (the ``[monitor]`` keys but ``policy``).
FLOAT_FIELDS = ("k_safe", "k_stiff", "band", "width", "rate", "reaction_time",
                "brake_decel", "margin", "rep_distance", "rep_full", "rep_force",
                "rep_damping", "rep_rate", "stop_distance", "hold_time", "stop_speed")

#: The compiled loop's parameters, one record: the feature flags, the policy's numbers,
#: ``df`` (the system's threshold, m) and ``fault_hold`` (s).
PARAMS_DTYPE = np.dtype([*((f, np.bool_) for f in FEATURE_NAMES),
                         *((f, np.float64) for f in FLOAT_FIELDS),
                         ("df", np.float64), ("fault_hold", np.float64)], align=True)

#: The loop's state carried from tick to tick, one record: ``detected`` (the hysteresis
#: memory), ``stiffness`` (last commanded K, N/m; NaN before the first tick), ``dc_prev``
#: (m, NaN: unknown), ``force`` (3,) N (repulsion on the left arm), ``t_stop`` (s in the
#: protective stop, NaN: not stopped), ``in_fault`` (the last tick was a fault),
#: ``t_hold`` (s since the fault cleared while the fault hold runs, NaN: no hold) and
#: ``held_fault`` (the code of the fault being held).
CARRY_DTYPE = np.dtype([("detected", np.bool_), ("stiffness", np.float64),
                        ("dc_prev", np.float64), ("force_x", np.float64),
                        ("force_y", np.float64), ("force_z", np.float64),
                        ("t_stop", np.float64), ("in_fault", np.bool_),
                        ("t_hold", np.float64), ("held_fault", np.int64)], align=True)

#: state codes (indices into STATES) the loop writes
SAFE = STATES.index("safe")
DETECTED = STATES.index("detected")
FAULT = STATES.index("fault")
STOP = STATES.index("stop")
#: fault codes with known geometry (out-of-limit angles: finite, dc and witness points known)
LIMIT_LEFT = FAULTS.index("limit_left")
LIMIT_RIGHT = FAULTS.index("limit_right")
