"""dualarm: self-collision monitoring for dual-arm upper-limb rehabilitation robots.

Implements the key point-key line segment model of the seed paper (two 7-DOF arms reduced
to key points A..E and segments AB, BC, CD, DE) with an exact, batched minimum distance.

Shape rule: joint angles are ``(..., 7)`` arrays in rad, points ``(..., 3)`` in metres;
functions broadcast over leading dimensions and return 0-d results for single inputs.
Units are SI everywhere.
"""

from dualarm.distance import sampled_segment_distance, segment_distance
from dualarm.kinematics import KEY_POINTS, SEGMENTS, Arm
from dualarm.monitor import CollisionMonitor, StiffnessPolicy
from dualarm.system import DistanceResult, DualArmSystem, pair_name

__version__ = "0.1.0"

__all__ = [
    "KEY_POINTS",
    "SEGMENTS",
    "Arm",
    "CollisionMonitor",
    "DistanceResult",
    "DualArmSystem",
    "StiffnessPolicy",
    "__version__",
    "pair_name",
    "sampled_segment_distance",
    "segment_distance",
]
