"""The collision monitor: stiffness policies and the fail-safe tick (see
:class:`CollisionMonitor`)."""

from dualarm.monitor.monitor import (
    FAULTS,
    POLICIES,
    STATES,
    CollisionMonitor,
    MonitorTrace,
    StiffnessPolicy,
    TickResult,
    closing_speed,
)

__all__ = [
    "FAULTS",
    "POLICIES",
    "STATES",
    "CollisionMonitor",
    "MonitorTrace",
    "StiffnessPolicy",
    "TickResult",
    "closing_speed",
]
