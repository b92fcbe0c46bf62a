"""Reading episode logs: checked on open, streamed, with one clear error for every kind of damage.

What the ``mcap`` reader does with damage (measured): the seeking reader
raises a misleading ``RecordLengthLimitExceeded`` on a truncated file, a cut
inside the summary raises ``struct.error``, and chunk decompression raises
zstd errors. All of them become :class:`DamagedLog` naming the file and
pointing at ``doraemon doctor --recover``; random bytes, empty files and
other tools' MCAP files (ROS 2 bags) become :class:`NotOurLog`.
"""

from __future__ import annotations

import io
import os
import struct
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, TypeVar, cast

import numpy as np
import zstandard
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Chunk
from mcap.records import Message as McapMessage
from mcap.stream_reader import CRCValidationError, get_chunk_data_stream
from mcap.summary import Summary

from doraemon_replay.errors import InputError
from doraemon_replay.files.inputs import open_input
from doraemon_replay.log import foxglove as fx

# The image codecs, re-exported: the reader's image API as it was.
from doraemon_replay.log.bundles import step_bundles
from doraemon_replay.log.codecs import RAW_DTYPES as RAW_DTYPES
from doraemon_replay.log.codecs import BadImage as BadImage
from doraemon_replay.log.codecs import decode_compressed as decode_compressed
from doraemon_replay.log.codecs import decode_raw as decode_raw
from doraemon_replay.log.codecs import image_pixels as image_pixels
from doraemon_replay.log.errors import DamagedLog, LogError, NewerSchema, NotOurLog, UnknownSchema
from doraemon_replay.log.message import Message as Message
from doraemon_replay.log.records import (
    EpisodeRecord,
    GoatTask,
    Metadata,
    Record,
    Seeds,
    StepRecord,
    SubgoalRecord,
    VlmRecord,
)
from doraemon_replay.log.schema import (
    CALIBRATION,
    DEPTH,
    METADATA_NAME,
    RGB,
    SEGMENTATION,
    version_problem,
)
from doraemon_replay.log.summary import read_open
from doraemon_replay.log.validate import RECORDS, BadRecord, check_metadata, decode_record
from doraemon_replay.log.validate import loads as json_loads
from doraemon_replay.numeric.quantize import mm_to_depth
from doraemon_replay.types import CameraIntrinsics, Observation, Task

if TYPE_CHECKING:
    from doraemon_replay.config import Config
    from doraemon_replay.world.episodes import Episode
    from doraemon_replay.world.goat import GoatEpisode
    from doraemon_replay.world.spec import HouseSpec

MAGIC = b"\x89MCAP0\r\n"
_UNBUILT = object()
R = TypeVar("R", bound=Record)
READ_ERRORS: tuple[type[BaseException], ...] = (McapError, struct.error, EOFError, ValueError,
                                                KeyError, IndexError, OSError)
READ_ERRORS = (*READ_ERRORS, zstandard.ZstdError)  # zstd decompression errors are their own
try:  # ISA-L's crc32: the same values as zlib's, five times faster (a chunk's CRC is checked)
    from isal.isal_zlib import crc32
except ImportError:  # pragma: no cover - a dependency; zlib's is the same function
    from zlib import crc32
READ_ERRORS = (*READ_ERRORS, DecodeError)  # a foxglove message whose bytes do not parse


def _damaged(path: Path, exc: BaseException) -> DamagedLog:
    detail = type(exc).__name__
    if str(exc):
        detail += f": {str(exc).splitlines()[0][:120]}"
    return DamagedLog(f"{path}: truncated or damaged log ({detail}); run "
                      f"'doraemon doctor {path} --recover OUT.mcap' to salvage its steps")


def check_version(path: Path, raw: dict[str, str]) -> None:
    """Refuse a log whose ``schema_version`` this toolkit cannot read: a newer one
    (:class:`NewerSchema`), or one that is not ``MAJOR.MINOR`` or older than any we wrote
    (:class:`UnknownSchema`); both exit 3."""
    found = version_problem(raw.get("schema_version"))
    if found is None:
        return
    kind, why = found
    by = raw.get("toolkit_version", "?")
    if kind == "newer":
        raise NewerSchema(f"{path}: {why}; it was written by doraemon-replay {by}: upgrade to "
                          "that version or newer")
    raise UnknownSchema(f"{path}: {why}, written by {by!r}: the log was edited or is not "
                        "ours; it cannot be read")


@dataclass
class DamagedChunk:
    """A chunk that fails its CRC or does not decompress, as its index describes it."""

    offset: int
    topics: list[str]  # empty when the index names none
    error: str
    start_ns: int
    end_ns: int


def open_log_file(path: Path) -> BinaryIO:
    """``path`` opened for reading; what is no regular file (a FIFO, a pipe, a device, a
    folder) is refused at once, never waited on."""
    try:
        return open_input(path)
    except InputError as exc:
        raise NotOurLog(str(exc)) from None


def check_magic(path: Path) -> None:
    try:
        with open_log_file(path) as fh:
            head = fh.read(len(MAGIC))
    except OSError as exc:
        raise NotOurLog(f"{path}: cannot be read ({exc.strerror})") from None
    if not head:
        raise NotOurLog(f"{path}: empty file, not a log")
    if head != MAGIC:
        raise NotOurLog(f"{path}: not an MCAP file, so not a doraemon-replay log")


class EpisodeLog:
    """An opened, checked log. Iterate its messages, steps, VLM records and frames."""

    def __init__(self, path: str | Path, *, validate: bool = True) -> None:
        """Open and check ``path``; with ``validate`` (the default) the metadata and every
        JSON record are checked as read (:mod:`doraemon_replay.log.validate`)."""
        self.path = Path(path)
        self.validate = validate
        check_magic(self.path)
        self._fh = open_log_file(self.path)
        try:
            self._reader = SeekingReader(self._fh, validate_crcs=True)
            fd = self._fh.fileno()
            opened = read_open(fd, os.fstat(fd).st_size, METADATA_NAME)
            summary: Summary | None
            if opened is not None:  # the usual file, read in a few reads
                header, summary, raw = opened.header, opened.summary, opened.metadata
            else:  # anything unusual: mcap's own reader, with its results and errors
                header = self._reader.get_header()
                summary = self._reader.get_summary()
                raw = None
                for record in self._reader.iter_metadata():
                    if record.name == METADATA_NAME:
                        raw = dict(record.metadata)
                        break
        except READ_ERRORS as exc:
            self._fh.close()
            raise _damaged(self.path, exc) from None
        if raw is None:
            self._fh.close()
            who = f"profile {header.profile!r}, written by {header.library!r}"
            hint = "; for a ROS 2 bag use 'doraemon import-ros2'" if header.profile == "ros2" else ""
            raise NotOurLog(f"{self.path}: an MCAP file from another tool ({who}), not a "
                            f"doraemon-replay log{hint}")
        if summary is None:
            self._fh.close()
            raise _damaged(self.path, EOFError("no summary section"))
        self.summary = summary
        try:
            check_version(self.path, raw)
        except LogError:
            self._fh.close()
            raise
        self.raw_metadata = raw
        # The decoded strings, for inspection; code reads the typed ``meta`` and its accessors.
        self.metadata: dict[str, Any] = Metadata.decode(raw)
        self.meta = Metadata.from_json(self.metadata)
        self._schemas = {sid: s.name for sid, s in summary.schemas.items()}
        # The recorded agent config, built once (the metadata check builds it), on first use.
        self._logged_config: Config | object | None = _UNBUILT
        if validate:
            try:
                self._logged_config = check_metadata(self.path, self.metadata, raw)
            except BaseException:
                self._fh.close()
                raise

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> EpisodeLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the metadata, typed ---------------------------------------------------------------
    @property
    def source(self) -> str:
        return self.meta.source

    @property
    def recovered(self) -> bool:
        return self.meta.recovered

    @property
    def config(self) -> Config:
        """The agent config the log was recorded with (the default config when it holds none,
        as a robot bag's import)"""
        return self.logged_config or self.meta.config_or_default()

    @property
    def logged_config(self) -> Config | None:
        """The recorded agent config, or None when the log holds none (built once: a
        config is frozen)."""
        if self._logged_config is _UNBUILT:
            self._logged_config = self.meta.logged_config()
        return cast("Config | None", self._logged_config)

    @property
    def task(self) -> Task | None:
        """The task the agent served (a GOAT log: its first subgoal's); None without one."""
        return self.meta.task_of()

    @property
    def seeds(self) -> Seeds:
        return self.meta.seeds_of()

    @property
    def house(self) -> HouseSpec | None:
        """The house of a sim log (None for a robot's); a malformed spec is a BadRecord."""
        try:
            return self.meta.house_spec()
        except ValueError as exc:
            raise BadRecord(f"{self.path}: the metadata's house spec is malformed ({exc}); "
                            "'doraemon doctor' lists what is wrong") from None

    @property
    def sim_episode(self) -> Episode | None:
        """The sim episode the log records (None for a robot's)."""
        return self.meta.sim_episode()

    @property
    def goat_episode(self) -> GoatEpisode | None:
        """A GOAT log's lifelong episode (None for any other log)."""
        return self.meta.goat_episode()

    @property
    def vlm_backend(self) -> str | None:
        """The VLM backend's label as recorded (``standin:<profile>``, ``gemini``, ...)."""
        return self.meta.vlm_backend

    @property
    def vlm_model(self) -> str | None:
        return self.meta.vlm_model

    @property
    def camera(self) -> CameraIntrinsics | None:
        """The camera intrinsics the metadata names (None when it names none)."""
        return self.meta.intrinsics()

    @property
    def goal_ids(self) -> list[int]:
        """The target objects of a sim episode (empty for a robot's)."""
        return self.meta.goal_ids()

    @property
    def goat_tasks(self) -> list[GoatTask]:
        """A GOAT log's subgoal sequence (metadata ``tasks``); empty for an ObjectNav log."""
        return self.meta.goat_tasks()

    @property
    def is_goat(self) -> bool:
        return self.meta.is_goat

    @property
    def embedder(self) -> str | None:
        return self.meta.embedder

    def topics(self) -> dict[str, int]:
        """Message count per topic (from the summary's statistics)."""
        stats = self.summary.statistics
        counts = stats.channel_message_counts if stats else {}
        return {ch.topic: counts.get(cid, 0) for cid, ch in self.summary.channels.items()}

    def messages(self, topics: Iterable[str] | None = None, *,
                 undecoded: Iterable[str] = (),
                 damaged: list[DamagedChunk] | None = None) -> Iterator[Message]:
        """Messages in the order they were written (decoded); damage raises DamagedLog.

        The protobuf messages of the ``undecoded`` topics come as their serialized bytes, a
        read-only ``memoryview`` of the chunk read (no copy of an image nobody looks at;
        it holds that chunk in memory while it lives): :func:`decode_message` decodes one.

        ``damaged``: a chunk that fails its CRC or does not decompress is appended to this
        list (with the topics its index names) and reading goes on after it, as doctor
        reads a log to say what the damage holds.
        """
        wanted = list(topics) if topics is not None else None
        raw = frozenset(undecoded)
        order = self._file_order(wanted) if damaged is None else \
            self._file_order_past_damage(wanted, damaged)
        try:
            for schema, channel, msg in order:
                name = schema.name if schema else ""
                data: Any
                if channel.topic in raw and channel.message_encoding != "json":
                    data = msg.data
                elif channel.message_encoding == "json":
                    if self.validate and channel.topic in RECORDS:
                        yield Message(channel.topic, msg.log_time, name, None, decode_record(
                            self.path, channel.topic, msg.data, msg.log_time))
                        continue
                    data = json_record(self.path, channel.topic, msg.data, msg.log_time)
                else:
                    data = _proto(name, msg.data)
                yield Message(channel.topic, msg.log_time, name, data)
        except READ_ERRORS as exc:
            raise _damaged(self.path, exc) from None

    def _file_order_past_damage(self, topics: list[str] | None, damaged: list[DamagedChunk]
                                ) -> Iterator[tuple[Any, Any, Any]]:
        """:meth:`_file_order`, one chunk after the other, a damaged chunk noted and passed."""
        summary = self.summary
        if not summary.chunk_indexes:
            yield from self._file_order(topics)
            return
        ids = None if topics is None else {cid for cid, ch in summary.channels.items()
                                           if ch.topic in topics}
        fd = self._fh.fileno()
        size = os.fstat(fd).st_size
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            held = set(index.message_index_offsets)
            if ids is not None and held and not ids.intersection(held):
                continue
            try:
                out = chunk_messages(read_chunk(fd, index.chunk_start_offset, size), ids)
            except READ_ERRORS as exc:
                names = sorted({summary.channels[c].topic for c in held
                                if c in summary.channels})
                damaged.append(DamagedChunk(index.chunk_start_offset, names,
                                            str(_damaged(self.path, exc)),
                                            index.message_start_time, index.message_end_time))
                continue
            for record in out:
                channel = summary.channels[record.channel_id]
                yield summary.schemas.get(channel.schema_id), channel, record

    def _file_order(self, topics: list[str] | None) -> Iterator[tuple[Any, Any, Any]]:
        """(schema, channel, message) in file order, one chunk in memory at a time.

        ``SeekingReader.iter_messages(log_time_order=False)`` queues every chunk's
        messages before yielding the first (its queue is first in, first out), so a long
        log was held whole in memory; this reads the chunks one by one, in file order.
        """
        summary = self.summary
        if not summary.chunk_indexes:
            yield from self._reader.iter_messages(topics=topics, log_time_order=False)
            return
        from doraemon_replay.runtime.executor import prefetch

        ids = None if topics is None else {cid for cid, ch in summary.channels.items()
                                           if ch.topic in topics}

        fd = self._fh.fileno()
        size = os.fstat(fd).st_size

        def offsets() -> Iterator[int]:
            for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                if ids is not None and index.message_index_offsets \
                        and not ids.intersection(index.message_index_offsets):
                    continue  # no message of these topics in this chunk
                yield index.chunk_start_offset

        # Each chunk is read (positioned reads: no shared file position), decompressed,
        # CRC-checked and parsed on a reader thread (reading, zstd and crc32 release the
        # GIL), the next one while this one's messages are handed on; an error is raised
        # in its place, after the messages of the chunks before it.
        for out in prefetch(lambda offset: chunk_messages(read_chunk(fd, offset, size), ids),
                            offsets(), ahead=2, threads=1, name="doraemon-read"):
            for record in out:
                channel = summary.channels[record.channel_id]
                yield summary.schemas.get(channel.schema_id), channel, record

    def records(self, kind: type[R]) -> Iterator[R]:
        """The records of one type (``log.records(StepRecord)``), in file order."""
        for m in self.messages([kind.TOPIC]):
            rec = m.record
            yield rec if isinstance(rec, kind) else kind.from_json(m.data)

    def episode_record(self) -> EpisodeRecord | None:
        """The ``/doraemon/episode`` record (None in a log cut before its end)."""
        last = None
        for rec in self.records(EpisodeRecord):
            last = rec
        return last

    def subgoal_records(self) -> list[SubgoalRecord]:
        """A GOAT log's subgoal records by index (a crashed log lacks its last ones)."""
        return sorted(self.records(SubgoalRecord), key=lambda rec: rec.index)

    def steps(self) -> Iterator[StepRecord]:
        """The step records, typed, in file order."""
        return self.records(StepRecord)

    def vlm_records(self) -> Iterator[VlmRecord]:
        """The VLM records (the replay cache), typed, in file order."""
        return self.records(VlmRecord)

    def episode(self) -> EpisodeRecord | None:
        """The ``/doraemon/episode`` record (None in a log cut before its end)."""
        return self.episode_record()

    def frames(self, *, segmentation: bool = True) -> Iterator[tuple[StepRecord, Observation]]:
        """Each step record with its observation as the agent saw it (pixels exact).

        Images are decoded a few steps ahead on worker threads (PNG decoding
        releases the GIL), in order, so the caller's work overlaps the decoding.
        """
        from doraemon_replay.runtime.executor import prefetch

        yield from prefetch(lambda b: (b[0], observation_from(*b)),
                            self.bundles(segmentation=segmentation))

    def bundles(self, *, segmentation: bool = True
                ) -> Iterator[tuple[StepRecord, dict[str, Any]]]:
        """What :meth:`frames` decodes: each step record with its image messages, not yet
        decoded (``observation_from(step, images)`` decodes them)."""

        topics = [RGB, DEPTH, CALIBRATION] + ([SEGMENTATION] if segmentation else [])
        for b in step_bundles(self, topics):
            if RGB in b.messages and DEPTH in b.messages:
                yield b.step, b.images()


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


_CHUNK_HEAD = struct.Struct("<QQQII")  # start and end times, uncompressed size and CRC, compression
_LENGTH = struct.Struct("<Q")


def read_chunk(fd: int, offset: int, size: int) -> Chunk:
    """The chunk record at ``offset`` of the open file ``fd`` (``size`` bytes long), as
    ``Chunk.read`` reads it past its opcode and length; safe on any thread.

    Its ``data`` is a view of the one buffer read, where ``Chunk.read`` copied it
    through a stream.
    """
    head = os.pread(fd, _RECORD_HEAD.size, offset) if offset < size else b""
    if len(head) < _RECORD_HEAD.size:
        raise EndOfFile()
    _, length = _RECORD_HEAD.unpack(head)
    start = offset + _RECORD_HEAD.size
    body = os.pread(fd, max(0, min(length, size - start)), start)  # a damaged length: the rest
    return chunk_record(body)


def chunk_record(body: bytes) -> Chunk:
    """``Chunk.read`` of a chunk record's ``body``, its records a view of ``body``; a body
    cut short reads as ``Chunk.read`` reads it (a cut field raises, cut records are short)."""
    if len(body) < _CHUNK_HEAD.size + _LENGTH.size:
        return cast("Chunk", Chunk.read(ReadDataStream(io.BytesIO(body))))  # its own error
    start_time, end_time, uncompressed_size, crc, name_length = _CHUNK_HEAD.unpack_from(body)
    pos = _CHUNK_HEAD.size + name_length
    if pos + _LENGTH.size > len(body):
        return cast("Chunk", Chunk.read(ReadDataStream(io.BytesIO(body))))
    view = memoryview(body)
    compression = str(view[_CHUNK_HEAD.size:pos], "utf-8")
    (data_length,) = _LENGTH.unpack_from(body, pos)
    data = view[pos + _LENGTH.size:pos + _LENGTH.size + data_length]
    if data_length and not data:
        raise EndOfFile()
    return Chunk(compression=compression, data=cast("bytes", data),
                 message_start_time=start_time, message_end_time=end_time,
                 uncompressed_crc=crc, uncompressed_size=uncompressed_size)


def chunk_messages(chunk: Chunk, ids: set[int] | None) -> list[McapMessage]:
    """The messages of ``chunk`` on the channels ``ids`` (all with None), its CRC checked.

    What ``mcap``'s ``breakup_chunk(chunk, validate_crc=True)`` returns, less its other
    records, but parsed in place: each message's ``data`` is a read-only view of the
    decompressed chunk (no payload is copied: a depth image is 460 KB), where
    ``breakup_chunk`` copied every image of the chunk through a stream. The chunk is
    parsed whole before any message is handed on, as ``breakup_chunk`` did.
    """
    if chunk.compression:
        data = _uncompressed(chunk)
    else:
        data = memoryview(chunk.data)
    if chunk.uncompressed_crc != 0:
        crc = crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    data = data.toreadonly()
    out: list[McapMessage] = []
    head, message_head, message = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from, Opcode.MESSAGE
    pos, end = 0, len(data)
    while pos < end:
        if pos + 9 > end:
            raise EndOfFile()
        opcode, length = head(data, pos)
        body, pos = pos + 9, pos + 9 + length
        if pos > end:
            raise EndOfFile()
        if opcode != message:
            continue  # the chunk's schema and channel records: the summary holds them
        if length < 22:
            raise EndOfFile()
        channel_id, sequence, log_time, publish_time = message_head(data, body)
        if ids is None or channel_id in ids:
            out.append(McapMessage(channel_id=channel_id, sequence=sequence, log_time=log_time,
                                   publish_time=publish_time,
                                   data=cast("bytes", data[body + 22:pos])))
    return out


_ZSTD = threading.local()  # a decompression context per thread (one is not thread-safe)


class _Buffers:
    """Decompression buffers, each one reused once no view of the chunk it holds is alive.

    A fresh bytes object per chunk (800 KB at 640x360) cost its page faults each time:
    its messages' views die on another thread, and malloc unmaps and maps it anew. A
    buffer is handed out as a view made under the lock, so no other thread can take it
    while it is in use; it is free again when that view and every view of it are gone
    (protobuf and JSON copy what they parse; an undecoded message's view keeps it).
    """

    KEEP = 6  # chunks alive at once: the prefetched ones, the current one, held messages
    LARGEST = 16 << 20  # a bigger chunk's buffer is not kept (memory held for nothing)

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Keep no buffer, with a new lock (a forked child's)."""
        self._lock = threading.Lock()
        self._kept: list[bytearray] = []

    def view(self, size: int) -> memoryview:
        """A writable view of ``size`` bytes of a buffer nothing else views."""
        with self._lock:
            for buf in self._kept:
                if len(buf) >= size and _unviewed(buf):
                    return memoryview(buf)[:size]
            buf = bytearray(size)
            if size <= self.LARGEST:
                if len(self._kept) >= self.KEEP:  # all in use: let the smallest go
                    self._kept.remove(min(self._kept, key=len))
                self._kept.append(buf)
            return memoryview(buf)


def _unviewed(buf: bytearray) -> bool:
    """Whether no view of ``buf`` is alive: Python refuses to resize a viewed bytearray."""
    try:
        buf.append(0)
    except BufferError:
        return False
    del buf[-1]
    return True


_BUFFERS = _Buffers()
# A child forked while another thread held the pool's lock would wait on it for ever.
os.register_at_fork(after_in_child=_BUFFERS.reset)


def _uncompressed(chunk: Chunk) -> memoryview:
    """A compressed chunk's records, decompressed as ``mcap`` does it (its own errors).

    zstd (what our writer uses) straight from the chunk's view into a reused buffer of
    the chunk's size (:class:`_Buffers`), with this thread's reused context; any other
    compression through ``mcap``.
    """
    if chunk.compression != "zstd":
        raw = Chunk(compression=chunk.compression, data=bytes(chunk.data), message_end_time=0,
                    message_start_time=0, uncompressed_crc=0,
                    uncompressed_size=chunk.uncompressed_size)
        stream, size = get_chunk_data_stream(raw, validate_crc=False)
        return memoryview(stream.read(size) if size else b"")
    context = getattr(_ZSTD, "context", None)
    if context is None:
        context = _ZSTD.context = zstandard.ZstdDecompressor()
    size = chunk.uncompressed_size
    out = _BUFFERS.view(size)
    with context.stream_reader(chunk.data) as reader:
        done = 0
        while done < size:
            got = reader.readinto(out[done:])
            if not got:
                break
            done += got
        if done != size or reader.read(1):
            raise zstandard.ZstdError(f"chunk decompresses to other than its {size} bytes")
    return out


def json_record(path: Path, topic: str, data: bytes | memoryview, log_time: int) -> Any:
    """A JSON message decoded, unchecked; text that is not JSON is a :class:`BadRecord`."""
    return json_loads(path, topic, data, log_time)


def decode_message(path: Path, schema_name: str, data: bytes | memoryview) -> Any:
    """A message of ``path`` that :meth:`EpisodeLog.messages` left undecoded, decoded as it
    would have been (damage raises DamagedLog)."""
    try:
        return _proto(schema_name, data)
    except READ_ERRORS as exc:
        raise _damaged(path, exc) from None


def _proto(schema_name: str, data: bytes | memoryview) -> Any:
    """A foxglove message parsed from its bytes; bytes of any other schema as they are."""
    kind = fx.MESSAGE_TYPES.get(schema_name)
    return kind.FromString(data) if kind is not None else bytes(data)


def intrinsics_from(cal: Any) -> CameraIntrinsics:
    k = list(cal.K)
    return CameraIntrinsics(int(cal.width), int(cal.height), k[0], k[4], k[2], k[5])


def observation_from(step: StepRecord, images: dict[str, Any]) -> Observation:
    rgb = image_pixels(images[RGB], rgb=True)
    depth = mm_to_depth(image_pixels(images[DEPTH]))
    seg = None
    if SEGMENTATION in images:
        seg = image_pixels(images[SEGMENTATION]).astype(np.int32)
    t_wc = step.camera_matrix()
    intr = intrinsics_from(images[CALIBRATION]) if CALIBRATION in images else \
        CameraIntrinsics.from_hfov(rgb.shape[1], rgb.shape[0], 131.0)
    return Observation(rgb=rgb, depth=depth, pose=step.pose.pose(), intrinsics=intr,
                       t_world_camera=t_wc, step=int(step.step), t_ns=int(step.t_ns),
                       segmentation=seg)


def open_log(path: str | Path) -> EpisodeLog:
    return EpisodeLog(path)
