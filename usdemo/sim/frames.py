"""Quaternion conventions of the phantom: those of :mod:`usdemo.quaternion` (scalar-first
``wxyz``, canonical ``w >= 0``), named here for the phantom's modules."""

from usdemo.quaternion import as_quat_array, canonical, geodesic_angle_deg, rotation_from_wxyz, wxyz_from_rotation

__all__ = ["as_quat_array", "canonical", "geodesic_angle_deg", "rotation_from_wxyz", "wxyz_from_rotation"]
