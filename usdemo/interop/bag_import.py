"""ROS bags (ROS 1 ``.bag``, ROS 2 folders with sqlite3 or mcap storage, bare ``.mcap``)
into a usdemo recording, through ``rosbags`` (no ROS installation needed).

Times: each message's ``header.stamp`` (the sender's acquisition time). Where a stamp is
zero, missing (``geometry_msgs/Wrench``) or earlier than the stream's previous stamp, the
bag's receive (log) time is used instead and the file says so in an event. The receive
time of every sample is kept as ``recv_ns``. The recording clock starts (``t0_utc_ns``,
ROS time being Unix time) at the earliest time the import uses or receives, so neither
``t_ns`` nor ``recv_ns`` is ever negative.

Counters per stream: ``received`` messages, ``reordered`` (stamps that went backwards),
``dropped`` (ROS 1 ``header.seq`` jumps), ``gaps`` (intervals over 1.5 median periods),
as the live drivers count them.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from usdemo.errors import RecordingError
from usdemo.interop import ros_messages as rm
from usdemo.interop.provenance import source_sha256
from usdemo.interop.ros_messages import InteropError
from usdemo.jobs import Job, Progress, should_stop

GAP_PERIODS = 1.5
_KIND = {"video": rm.IMAGE_TYPES, "imu": rm.IMU_TYPES, "ft": rm.WRENCH_TYPES}
_WHAT = {"video": "--video-topic", "imu": "--imu-topic", "ft": "--ft-topic"}


@dataclasses.dataclass
class TopicRow:
    topic: str
    msgtype: str
    count: int
    first_ns: int
    last_ns: int

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) * 1e-9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclasses.dataclass
class ImportResult:
    path: Path
    source: str
    samples: dict[str, int]
    counters: dict[str, dict[str, int]]
    fallbacks: dict[str, int]
    message: str


def open_bag(bag):
    """An opened ``rosbags`` AnyReader, or a one-line InteropError."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    path = Path(bag)
    if not path.exists():
        raise InteropError(f"{path}: no such bag: check the path (a ROS 1 .bag file, a ROS 2 bag folder or an .mcap file)")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InteropError(f"{path}: not a ROS bag that can be read ({first}): give a ROS 1 .bag file, "
                           "a ROS 2 bag folder (metadata.yaml) or an .mcap file") from None
    return reader


def list_topics(bag) -> list[TopicRow]:
    """Every topic of the bag: type, message count, first and last receive time."""
    reader = open_bag(bag)
    try:
        rows = {}
        for conn in reader.connections:
            rows.setdefault(conn.topic, TopicRow(conn.topic, conn.msgtype, 0, 0, 0))
        for conn, t, _ in reader.messages():
            row = rows[conn.topic]
            row.first_ns = t if row.count == 0 else min(row.first_ns, t)
            row.last_ns = max(row.last_ns, t)
            row.count += 1
        return sorted(rows.values(), key=lambda r: r.topic)
    finally:
        reader.close()


def format_topics(bag, rows: list[TopicRow]) -> str:
    lines = [f"{bag}: {len(rows)} topics", f"  {'topic':<32} {'type':<34} {'messages':>9} {'rate Hz':>9}  usable as"]
    for r in rows:
        use = next((_WHAT[k] for k, types in _KIND.items() if r.msgtype in types), "-")
        lines.append(f"  {r.topic:<32} {r.msgtype:<34} {r.count:>9} {r.rate_hz:>9.2f}  {use}")
    return "\n".join(lines)


def _connections(reader, bag, topics: dict[str, str | None]) -> dict[str, list]:
    by_topic: dict[str, list] = {}
    for conn in reader.connections:
        by_topic.setdefault(conn.topic, []).append(conn)
    out = {}
    for stream, topic in topics.items():
        if topic is None:
            continue
        conns = by_topic.get(topic)
        if not conns:
            raise InteropError(f"{bag}: has no topic {topic!r} ({_WHAT[stream]}); see `usdemo import bag {bag} --list`")
        bad = [c.msgtype for c in conns if c.msgtype not in _KIND[stream]]
        if bad:
            raise InteropError(f"{bag}: topic {topic!r} carries {bad[0]}, but {_WHAT[stream]} needs {' or '.join(_KIND[stream])}")
        out[stream] = conns
    return out


class _StreamTimes:
    """The time rule and counters of one imported stream."""

    def __init__(self) -> None:
        self.t: list[int] = []
        self.recv: list[int] = []
        self.seq: list[int] = []
        self.last_stamp: int | None = None
        self.last_seq: int | None = None
        self.fallbacks = 0
        self.first_fallback_ns: int | None = None
        self.reordered = 0
        self.dropped = 0

    def take(self, stamp: int | None, recv: int, seq: int | None) -> int:
        use_stamp = stamp is not None and stamp > 0 and (self.last_stamp is None or stamp >= self.last_stamp)
        if stamp is not None and stamp > 0 and self.last_stamp is not None and stamp < self.last_stamp:
            self.reordered += 1
        if use_stamp:
            self.last_stamp = stamp
            t = stamp
        else:
            self.fallbacks += 1
            t = recv
            if self.first_fallback_ns is None:
                self.first_fallback_ns = recv
        if seq is not None:
            if self.last_seq is not None and seq > self.last_seq + 1:
                self.dropped += seq - self.last_seq - 1
            self.last_seq = seq if self.last_seq is None else max(seq, self.last_seq)
        self.t.append(t)
        self.recv.append(recv)
        self.seq.append(-1 if seq is None else seq)
        return t

    def gaps(self) -> int:
        if len(self.t) < 3:
            return 0
        dt = np.diff(np.sort(np.asarray(self.t, dtype=np.int64)))
        period = float(np.median(dt))
        return int(np.sum(dt > GAP_PERIODS * period)) if period > 0 else 0


def _decode_frame(msg, topic: str, scale16: float) -> np.ndarray:
    if hasattr(msg, "encoding"):
        return rm.image_to_rgb(msg, topic, scale16)
    return rm.compressed_to_rgb(msg, topic)


def import_bag(bag, out, *, video_topic: str, imu_topic: str | None = None, ft_topic: str | None = None,
               subject: str, operator: str = "", notes: str = "", compression: str = "default", stop=None) -> Job[ImportResult]:
    """Job: write the bag's video (and pose, force) topics as a new recording ``out``."""
    from usdemo.recording import RecordingWriter

    out = Path(out)
    if out.exists():
        raise RecordingError(f"{out}: already exists; recordings are never overwritten: choose a new name")
    if not subject or not subject.strip():
        raise InteropError("a subject pseudonym is required (--subject S07); never a patient's name")
    reader = open_bag(bag)
    writer = None
    try:
        conns = _connections(reader, bag, {"video": video_topic, "imu": imu_topic, "ft": ft_topic})
        stream_of = {c.id: s for s, cs in conns.items() for c in cs}
        topic_of = {"video": video_topic, "imu": imu_topic, "ft": ft_topic}
        yield Progress("prepare", stage="scan", message=f"reading the times in {bag}")
        counts = {s: 0 for s in conns}
        first, last = {s: None for s in conns}, {s: 0 for s in conns}
        # The times the import will use (the same rule as below), so that t = 0 is the earliest of them.
        scan = {s: _StreamTimes() for s in conns}
        first_video = None
        max16 = 0
        for conn, t, raw in reader.messages(connections=[c for cs in conns.values() for c in cs]):
            s = stream_of[conn.id]
            counts[s] += 1
            first[s] = t if first[s] is None else min(first[s], t)
            last[s] = max(last[s], t)
            msg = reader.deserialize(raw, conn.msgtype)
            scan[s].take(rm.header_stamp_ns(msg), t, None)
            if s == "video" and (first_video is None or getattr(first_video, "encoding", "").lower() in rm._SIXTEEN):
                if first_video is None:
                    first_video = msg
                if getattr(msg, "encoding", "").lower() in rm._SIXTEEN:
                    max16 = max(max16, int(rm.raw_image_array(msg, video_topic).max()))
            if should_stop(stop):
                yield Progress("stopped", message="import stopped before anything was written")
                return None
        if first_video is None:
            raise InteropError(f"{bag}: topic {video_topic!r} has no messages: there is nothing to import")
        scale16 = 255.0 / max16 if max16 > 0 else 1.0
        frame0 = _decode_frame(first_video, video_topic, scale16)
        # t = 0 at the earliest time used (a stamp, or a receive time where the stamp is not
        # used) or received: an IMU stamped before the first message arrived is not before zero.
        t0 = min(min(st.t) for st in scan.values() if st.t)
        t0 = min([t0] + [v for v in first.values() if v is not None])
        ros1 = not reader.is2
        sha = source_sha256(bag)
        specs = {}
        for s in conns:
            rate = (counts[s] - 1) / ((last[s] - first[s]) * 1e-9) if counts[s] > 1 and last[s] > first[s] else 0.0
            attrs = {"ros_topic": topic_of[s], "ros_type": conns[s][0].msgtype}
            if s == "video" and max16:
                attrs["scaled_16bit"] = f"16-bit frames multiplied by 255/{max16} into 8 bits"
            specs[s] = {"source": f"rosbag sha256:{sha}:{topic_of[s]}", "nominal_rate_hz": round(rate, 3),
                        "has_recv": True, "has_seq": ros1, "attrs": attrs}
        source = f"ROS {'1' if ros1 else '2'} bag, sha256 {sha}"  # no part of its path: a bag may be named after a patient
        writer = RecordingWriter(
            out, subject=subject, operator=operator, notes=notes, frame_shape=frame0.shape[:2], streams=specs,
            compression=compression, t0_utc_ns=t0,
            extra_attrs={"imported_from": source,
                         "import_clock": "t_ns = ROS time (header.stamp, else bag receive time) - t0_utc_ns"},
        )
        writer.event(0, "import", f"imported from {source} by usdemo import bag")
        times = {s: _StreamTimes() for s in conns}
        total = sum(counts.values())
        done = 0
        for conn, recv, raw in reader.messages(connections=[c for cs in conns.values() for c in cs]):
            s = stream_of[conn.id]
            msg = reader.deserialize(raw, conn.msgtype)
            st = times[s]
            t = st.take(rm.header_stamp_ns(msg), recv, rm.header_seq(msg) if ros1 else None)
            kw = {"recv_ns": recv - t0, **({"seq": st.seq[-1]} if ros1 else {})}
            if s == "video":
                frame = _decode_frame(msg, video_topic, scale16)
                if frame.shape != frame0.shape:
                    raise InteropError(f"{video_topic}: frame {len(st.t) - 1} is {frame.shape[1]}x{frame.shape[0]}, "
                                       f"the first was {frame0.shape[1]}x{frame0.shape[0]}: a recording has one frame size")
                writer.append("video", frame, t - t0, **kw)
            elif s == "imu":
                writer.append("imu", rm.imu_orientation(msg, imu_topic, len(st.t) - 1), t - t0, **kw)
            else:
                writer.append("ft", rm.wrench_values(msg), t - t0, **kw)
            done += 1
            if done % 200 == 0 or done == total:
                yield Progress("step", stage="import", step=done, steps=total)
            if should_stop(stop):
                raise _Stopped()
        counters, fallbacks = {}, {}
        for s, st in times.items():
            counters[s] = {"received": len(st.t), "reordered": st.reordered, "dropped": st.dropped, "gaps": st.gaps()}
            writer.set_counters(s, counters[s])
            fallbacks[s] = st.fallbacks
            if st.fallbacks:
                writer.event(st.first_fallback_ns - t0, "time_fallback",
                             f"{s}: {st.fallbacks} of {len(st.t)} messages had a zero, missing or backward header.stamp; "
                             "their bag receive time is used")
        writer.close()
        samples = {s: len(st.t) for s, st in times.items()}
        told = "; ".join(f"{s} {n}" + (f" ({fallbacks[s]} on receive time)" if fallbacks[s] else "") for s, n in samples.items())
        message = f"wrote {out}: {told} samples from {source}"
        result = ImportResult(out, source, samples, counters, fallbacks, message)
        yield Progress("done", message=message, result=result)
        return result
    except _Stopped:
        _discard(writer, out)
        yield Progress("stopped", message=f"import stopped; {out} was not written")
        return None
    except BaseException:
        _discard(writer, out)
        raise
    finally:
        reader.close()


class _Stopped(Exception):
    pass


def _discard(writer, out: Path) -> None:
    """Throw away a half-written import: the output name was free when we began."""
    if writer is None or writer._closed:
        return
    writer.abort()
    try:
        os.unlink(out)
    except FileNotFoundError:
        pass
