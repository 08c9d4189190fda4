"""The minimum distance between the two arms: segment distances, the dual-arm system and
its compiled kernels.

This package's ``__init__`` imports nothing, so that ``dualarm.distance.system`` served by
the ahead-of-time kernel (:mod:`dualarm._aot`) never imports numba.
"""
