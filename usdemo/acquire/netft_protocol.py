"""The ATI Net F/T Raw Data Transfer (RDT) protocol: requests, records, status words.

Pure functions and constants, no sockets, so the driver and the twin's tests share one
definition of the bytes. See docs/netft.md (the protocol as ATI documents it, and the twin).

- Request, 8 bytes big-endian ``>HHI``: header 0x1234, command, sample count (0 = stream
  until stopped).
- Response record, 36 bytes big-endian ``>III6i``: rdt_sequence, ft_sequence, status,
  Fx, Fy, Fz, Tx, Ty, Tz in counts. In buffered mode one datagram carries 1-40 records
  back to back.
"""

from __future__ import annotations

import dataclasses
import struct

import numpy as np

RDT_PORT = 49152
RDT_HEADER = 0x1234

CMD_STOP = 0x0000
CMD_START_REALTIME = 0x0002
CMD_START_BUFFERED = 0x0003
CMD_SET_SOFTWARE_BIAS = 0x0042
COMMAND_NAMES = {
    CMD_STOP: "stop",
    CMD_START_REALTIME: "start realtime",
    CMD_START_BUFFERED: "start buffered",
    CMD_SET_SOFTWARE_BIAS: "set software bias",
}

REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")
RECORD_SIZE = RECORD.size  # 36
MAX_RECORDS_PER_DATAGRAM = 40

# numpy view of the same layout: parsing a 40-record datagram is one frombuffer call.
RECORD_DTYPE = np.dtype(
    [("rdt_sequence", ">u4"), ("ft_sequence", ">u4"), ("status", ">u4"), ("counts", ">i4", (6,))]
)
assert RECORD_DTYPE.itemsize == RECORD_SIZE

SEQ_MOD = 1 << 32


class MalformedDatagram(ValueError):
    """A datagram that is not 1-40 whole RDT records (counted by the driver, never raised to users)."""


def pack_request(command: int, count: int = 0) -> bytes:
    """The 8-byte RDT request for ``command``; ``count`` 0 streams until stopped."""
    return REQUEST.pack(RDT_HEADER, command, count)


def unpack_request(payload: bytes) -> tuple[int, int]:
    """(command, count) of an RDT request; ValueError if it is not one."""
    if len(payload) != REQUEST.size:
        raise ValueError(f"RDT request must be {REQUEST.size} bytes, got {len(payload)}")
    header, command, count = REQUEST.unpack(payload)
    if header != RDT_HEADER:
        raise ValueError(f"RDT request header must be 0x{RDT_HEADER:04x}, got 0x{header:04x}")
    return command, count


def pack_records(rdt_sequence, ft_sequence, status, counts) -> bytes:
    """Records back to back, as the box sends them (arrays of equal length N, counts (N, 6))."""
    counts = np.asarray(counts)
    n = counts.shape[0]
    out = np.empty(n, dtype=RECORD_DTYPE)
    out["rdt_sequence"] = np.asarray(rdt_sequence, dtype=np.uint64) % SEQ_MOD
    out["ft_sequence"] = np.asarray(ft_sequence, dtype=np.uint64) % SEQ_MOD
    out["status"] = status
    out["counts"] = counts
    return out.tobytes()


def parse_datagram(payload: bytes) -> np.ndarray:
    """The records of one RDT datagram as a structured array (fields of RECORD_DTYPE).

    Raises MalformedDatagram unless the payload is 1-40 whole 36-byte records: a
    truncated or padded datagram cannot be split into records safely.
    """
    size = len(payload)
    if size == 0 or size % RECORD_SIZE:
        raise MalformedDatagram(f"RDT datagram of {size} bytes is not a whole number of {RECORD_SIZE}-byte records")
    if size // RECORD_SIZE > MAX_RECORDS_PER_DATAGRAM:
        raise MalformedDatagram(f"RDT datagram holds {size // RECORD_SIZE} records, more than {MAX_RECORDS_PER_DATAGRAM}")
    return np.frombuffer(payload, dtype=RECORD_DTYPE)


def seq_delta(new: int, last: int) -> int:
    """int32(new - last): the signed distance between two u32 sequence numbers, wrap-safe."""
    d = (new - last) % SEQ_MOD
    return d - SEQ_MOD if d >= SEQ_MOD // 2 else d


# Status word. 0 is healthy; 0x80010000 (summary + monitor condition) is the one
# condition the Net F/T software treats as a warning; any other non-zero word is an error.
STATUS_OK = 0x00000000
STATUS_MONITOR_WARNING = 0x80010000
STATUS_BITS = {
    31: "error summary",
    20: "RDT communication error",
    17: "saturation or A/D error",
    16: "monitor condition",
}
_ADVICE = {
    16: "check the monitor thresholds on the box's web page",
    17: "reduce the load or check the transducer cable",
    20: "check the Ethernet link and that only one client streams",
}


@dataclasses.dataclass(frozen=True)
class StatusReport:
    word: int
    severity: str  # "ok", "warning" or "error"
    flags: tuple[str, ...]

    @property
    def message(self) -> str:
        """One line for stats.last_error: severity, the word, what is set, what to do."""
        if self.severity == "ok":
            return ""
        advice = [_ADVICE[b] for b in sorted(_ADVICE) if self.word >> b & 1]
        text = f"{self.severity}: Net F/T status 0x{self.word:08x} ({', '.join(self.flags)})"
        return text + ("; " + "; ".join(advice) if advice else "")


def decode_status(word: int) -> StatusReport:
    """Name the set bits of an RDT status word; unnamed bits are reported as ``bit N``."""
    word = int(word) & 0xFFFFFFFF
    if word == STATUS_OK:
        return StatusReport(word, "ok", ())
    flags = tuple(STATUS_BITS.get(bit, f"bit {bit}") for bit in range(31, -1, -1) if word >> bit & 1)
    severity = "warning" if word == STATUS_MONITOR_WARNING else "error"
    return StatusReport(word, severity, flags)
