"""dualarm: self-collision monitoring for dual-arm upper-limb rehabilitation robots.

Implements the key point-key line segment model of the paper (two 7-DOF arms reduced
to key points A..E and segments AB, BC, CD, DE) with an exact, batched minimum distance.

Shape rule: joint angles are ``(..., 7)`` arrays in rad, points ``(..., 3)`` in metres;
functions broadcast over leading dimensions and return 0-d results for single inputs.
Units are SI everywhere.
"""

from dualarm._aot import kernel_info
from dualarm.distance.system import DistanceResult, DualArmSystem, pair_name
from dualarm.model.arm import KEY_POINTS, SEGMENTS, Arm

__version__ = "0.1.0"

# Names loaded on first use: their modules import numba (the segment functions) or the
# monitor with its policy loop (numba's JIT when the ahead-of-time module is not built),
# so that `import dualarm` and a distance from the ahead-of-time kernel never import numba
# (dualarm._aot).
_LAZY = {
    "CollisionMonitor": "dualarm.monitor",
    "StiffnessPolicy": "dualarm.monitor",
    "sampled_segment_distance": "dualarm.distance.segment",
    "segment_distance": "dualarm.distance.segment",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'dualarm' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "KEY_POINTS",
    "SEGMENTS",
    "Arm",
    "CollisionMonitor",
    "DistanceResult",
    "DualArmSystem",
    "StiffnessPolicy",
    "__version__",
    "kernel_info",
    "pair_name",
    "sampled_segment_distance",
    "segment_distance",
]
