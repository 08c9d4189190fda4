"""The collision monitor: stiffness policies (:mod:`dualarm.monitor.policy`) and the
fail-safe tick (:class:`CollisionMonitor`, :mod:`dualarm.monitor.monitor`)."""

from dualarm.monitor.monitor import (
    DEFAULT_FAULT_HOLD,
    FAULTS,
    POLICIES,
    STATES,
    UPSTREAM_FAULTS,
    CollisionMonitor,
    MonitorTrace,
    StiffnessPolicy,
    TickResult,
    closing_speed,
)
from dualarm.monitor.policy import MAX_FAULT_HOLD, settings_from_record, settings_record

__all__ = [
    "DEFAULT_FAULT_HOLD",
    "FAULTS",
    "MAX_FAULT_HOLD",
    "POLICIES",
    "STATES",
    "UPSTREAM_FAULTS",
    "CollisionMonitor",
    "MonitorTrace",
    "StiffnessPolicy",
    "TickResult",
    "closing_speed",
    "settings_from_record",
    "settings_record",
]
