"""One colour per quantity across the app: every tab draws x, y, z and the pose angles alike.

x red, y green, z blue, as on every axis triad (so Fz is blue on Acquire and on
Annotate); the quaternion's w and the tilt angle get colours of their own. The label
colours (good, unacceptable, absent, undecided) are ColorBrewer Dark2, safe for the
common colour-blindnesses.
"""

from __future__ import annotations

from PySide6.QtGui import QColor

AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")  # x, y, z
FORCE_COLOURS = AXIS_COLOURS  # Fx, Fy, Fz
TORQUE_COLOURS = AXIS_COLOURS  # Tx, Ty, Tz
QUAT_COLOURS = ("#444444",) + AXIS_COLOURS  # w, x, y, z
ANGLE_COLOURS = ("#7b2cbf",) + AXIS_COLOURS[:2]  # tilt, roll (about x), pitch (about y)
MARKER_COLOUR = "#c2185b"  # markers a sonographer set while recording (Ctrl+M)


def qcolor(hex_colour: str) -> QColor:
    """The palette colour as a QColor, for painters that do not take strings."""
    return QColor(hex_colour)
