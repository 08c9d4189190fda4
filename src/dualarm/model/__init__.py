"""The robot description: rigid transforms, arms (DH table or URDF chain) and key points.

Nothing here computes a distance; :mod:`dualarm.distance` builds on it.
"""
