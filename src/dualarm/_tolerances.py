"""Every numerical tolerance of dualarm, in one place.

Each value is documented with its unit and the reason for its size. Change them here only,
then delete the numba cache (``*.nbi`` and ``*.nbc`` in src/dualarm/distance/__pycache__ and
src/dualarm/monitor/__pycache__): the compiled kernels bake these values in and numba does
not track this module as a dependency.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    """Tolerances used across dualarm (all SI units).

    Attributes
    ----------
    zero_length_sq : float, m^2
        A segment whose squared length is at most this is treated as a point. 1e-24 m^2 is a
        length of 1e-12 m (a picometre): far below any physical link, so short segments stay
        segments (an FCL port used 1e-6 on the *squared* length, i.e. 1 mm, which silently
        turned short links into points).
    parallel_sin_sq : float, dimensionless
        Two segments are treated as parallel when ``|d1 x d2|^2 <= parallel_sin_sq * |d1|^2 *
        |d2|^2``, i.e. the angle between them is below about 1e-8 rad. Near that angle both
        branches lose accuracy in opposite directions: the general formula's error grows like
        eps / angle (cancellation), the parallel branch's (overlap midpoint) like
        angle * length / 2. 1e-8 rad ~ sqrt(eps) balances the two, for a worst distance error
        of about 5e-9 m per metre of segment (measured against exact rational arithmetic,
        tests/distance/test_segment.py). The earlier value 1e-14 (1e-7 rad) gave 3.4e-8 m per metre.
        For exactly parallel segments the parallel branch is exact.
    joint_limit : float, rad
        How far a joint angle may lie outside its limit before it is rejected (1e-6 rad).
        Absorbs round-off from degree conversion and encoder quantisation, nothing more.
    max_coordinate : float, m
        Largest coordinate magnitude accepted by the segment-distance functions (1e30 m). The
        closed form multiplies four lengths (``b * f - c * e``), which overflows float64 for
        coordinates near 1e77 m and turned finite input into NaN; anything this large is a
        units error, so it is rejected instead.
    rigid : float, dimensionless
        Largest allowed deviation of ``R^T R`` from the identity and of ``det R`` from 1 for a
        transform to count as rigid (1e-6).
    """

    zero_length_sq: float = 1e-24
    parallel_sin_sq: float = 1e-16
    joint_limit: float = 1e-6
    rigid: float = 1e-6
    max_coordinate: float = 1e30


TOL = Tolerances()
