"""A link of an arm and its collision geometry."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["LinkGeometry"]


@dataclass(frozen=True, eq=False)
class LinkGeometry:
    """One link of a URDF arm and its collision geometry.

    Attributes
    ----------
    name : str
    frame : int
        Index into :meth:`Arm.frames` of the chain frame the link is rigid in.
    origin : ndarray, shape (4, 4)
        The link frame in that chain frame.
    meshes : tuple of (vertices (V, 3) float64 m, faces (F, 3) int64)
        Collision geometry in the LINK frame (URDF collision origin and scale applied,
        primitives triangulated).
    """

    name: str
    frame: int
    origin: np.ndarray = field(repr=False)
    meshes: tuple = field(default=(), repr=False)
