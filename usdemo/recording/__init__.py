"""The HDF5 recording format v1: one file per scanning session (docs/recording-format.md).

Write with :class:`RecordingWriter`, read with :meth:`Recording.open`, repair a file
left by a crashed writer with :func:`recover`. :mod:`usdemo.recording.interp` resamples
pose and force at arbitrary times without a file. :mod:`usdemo.recording.frame_cache`
decodes frames ahead of a cursor (in :mod:`usdemo.recording.decoder`'s helper process)
for the Annotate tab.
"""

from usdemo.recording import interp
from usdemo.recording.compression import COMPRESSIONS, DEFAULT_COMPRESSION
from usdemo.recording.reader import Event, FrameSamples, Recording, Stream
from usdemo.recording.recover import RecoverResult, recover, rewrite
from usdemo.recording.schema import COUNTER_NAMES, FORMAT, FORMAT_VERSION, SIM_FRAME_TRUTH
from usdemo.recording.writer import DiskFullError, RecordingWriter

__all__ = [
    "COMPRESSIONS",
    "COUNTER_NAMES",
    "DEFAULT_COMPRESSION",
    "FORMAT",
    "FORMAT_VERSION",
    "SIM_FRAME_TRUTH",
    "DiskFullError",
    "Event",
    "FrameSamples",
    "Recording",
    "RecordingWriter",
    "RecoverResult",
    "Stream",
    "interp",
    "recover",
    "rewrite",
]
