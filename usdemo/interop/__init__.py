"""Other tools' files in and out (no Qt): ROS bags and DICOM cines in; PLUS sequence
files, MCAP, CSV and portable HDF5 out. See docs/interop.md.

Imports write through :class:`usdemo.recording.RecordingWriter` (recording format v1,
never overwriting); long imports and exports are jobs (:mod:`usdemo.jobs`).
"""

from usdemo.interop.ros_messages import InteropError

__all__ = ["InteropError"]
