"""Other tools' files in and out (no Qt): ROS bags and DICOM cines in; PLUS sequence
files, MCAP, CSV and portable HDF5 out. See docs/interop.md.

Imports write through :class:`usdemo.recording.RecordingWriter` (recording format v1,
never overwriting); long imports and exports are jobs (:mod:`usdemo.jobs`).
"""

from usdemo.errors import UsdemoError


class InteropError(UsdemoError):
    """A file of another tool cannot be read or written as asked."""


__all__ = ["InteropError"]
