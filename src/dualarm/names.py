"""Names defined once for the whole package, in a module that imports nothing heavy.

``dualarm.monitor`` (policies, states, fault reasons) and ``dualarm.sim.controller``
(set-point modes) re-export these; the config checker and the log reader read them from
here, so loading a config or a log (and ``dualarm distance``, which the ahead-of-time
kernel serves without numba, see dualarm._aot) never imports numba.
"""

from __future__ import annotations

#: States of a monitor tick (``TickResult.state``; the log's ``state`` column).
STATES: tuple[str, ...] = ("safe", "detected", "fault", "stop")
#: Stiffness policies of the monitor (``--policy``, ``[monitor] policy``).
POLICIES: tuple[str, ...] = ("paper", "hysteresis", "smooth", "speed-aware", "repulsion",
                             "stop", "combined")
#: Fault codes (index = code); 0 means no fault.
FAULTS: tuple[str, ...] = (
    "", "nonfinite_left", "nonfinite_right", "limit_left", "limit_right", "missing_left",
    "missing_right", "shape_left", "shape_right", "time", "stale_left", "stale_right",
    "internal",
)
#: Set-point behaviour of the simulated impedance controller (``[sim] setpoint``).
SETPOINT_MODES: tuple[str, ...] = ("continuous", "fixed")
