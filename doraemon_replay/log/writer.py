"""Writing one episode log: metadata first, every step flushed, encoding off the hot path.

All MCAP writes happen on one writer thread fed through an ordered queue, so
the bytes are the same on every run however the threads are scheduled, and
the caller's loop never waits for serialising or compressing a frame (RGB, depth
and segmentation are raw images, rgb8 and 16UC1, that the chunk's zstd compresses). Small
records are handed over in one batch with the next frame or ``end_step`` (one
wake-up of the writer thread instead of one per record), in the order queued. Each
``end_step`` finishes the chunk in progress and flushes the file, so a
recorder killed at any moment leaves every completed step recoverable.
"""

from __future__ import annotations

import json
import os
import queue
import threading
from collections.abc import Iterable, Mapping
from contextlib import suppress
from pathlib import Path
from typing import IO, Any, cast

import numpy as np
from mcap.writer import CompressionType, IndexType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from doraemon_replay import __version__
from doraemon_replay.files.outputs import (
    OutputExists,
    check_output,
    output_error,
    partial_path,
    publish,
)
from doraemon_replay.log import foxglove as fx
from doraemon_replay.log.records import JSON_SCHEMAS, EmbeddingRecord, Metadata, Record, schema_bytes
from doraemon_replay.log.schema import (
    CALIBRATION,
    DEPTH,
    LOG,
    METADATA_NAME,
    POSE,
    PROFILE,
    PROTOBUF_TOPICS,
    RGB,
    SCENE,
    SEGMENTATION,
    TF,
)
from doraemon_replay.numeric import compiled
from doraemon_replay.numeric.quantize import logged_mm
from doraemon_replay.types import CameraIntrinsics, Observation, Pose
from doraemon_replay.world.parts import Part

LIBRARY = f"doraemon-replay/{__version__}"
_STOP = object()


def visible_ids(segmentation: np.ndarray, min_pixels: int) -> list[int]:
    """Object ids covering at least ``min_pixels`` of a segmentation frame (0, no object, left
    out), ascending: a step record's ``visible_objects``. An int32 frame's ids within
    0..65535 (the sim's) are counted by the compiled kernel, with the GIL released."""
    kern = compiled.kernels()
    seg = np.asarray(segmentation)
    if kern is not None and seg.dtype == np.int32 and seg.flags.c_contiguous \
            and seg.ctypes.data % 4 == 0 and isinstance(min_pixels, int | np.integer):
        # no id has more pixels than the frame: any threshold past that (or below 1) is one
        least = min(max(int(min_pixels), 0), seg.size + 1)
        found = kern.seg_ids(seg, least)
        if found is not None:
            return cast(list[int], np.frombuffer(found, dtype=np.int32).tolist())
    ids, counts = np.unique(seg, return_counts=True)
    return [int(i) for i, c in zip(ids, counts, strict=True) if i != 0 and c >= min_pixels]


def dumps(payload: dict[str, Any]) -> bytes:
    """Our JSON: sorted keys, shortest round-trip floats, no NaN or infinity."""
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def embedding_from(payload: Mapping[str, Any]) -> np.ndarray:
    """The exact vector of an ``/doraemon/embedding`` record."""
    return EmbeddingRecord.from_json(payload).vector()


def _open_partial(path: Path, *, overwrite: bool) -> Path:
    """Check ``path`` may be written and claim ``path.partial`` for writing."""
    check_output(path, force=overwrite)
    partial = partial_path(path)
    if partial.exists() and not overwrite:
        raise OutputExists(f"{partial} exists: an unfinished earlier write (salvage it with "
                           f"'doraemon doctor {partial} --recover OUT.mcap', or remove it)")
    try:
        partial.touch()
    except OSError as exc:
        raise output_error(partial, exc) from None
    return partial


def _surfaced(partial: Path, exc: BaseException) -> BaseException:
    """A writer-thread error as the caller sees it: an OS error is one input-error line."""
    return output_error(partial, exc) if isinstance(exc, OSError) else exc


class LogWriter:
    """One MCAP episode log. Use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | Path, metadata: Metadata | Mapping[str, str], *,
                 overwrite: bool = False, extra_topics: Iterable[str] = (),
                 compressed_rgb: bool = False) -> None:
        """``metadata``: the record (a new log) or its MCAP strings as read (a copy).
        ``compressed_rgb``: the RGB channel holds ``foxglove.CompressedImage`` (a ROS 2 bag's
        own JPEG or PNG frames, given to :meth:`robot_frame` as ``(format, bytes)``)."""
        self.path = Path(path)
        strings = metadata.to_mcap() if isinstance(metadata, Metadata) else dict(metadata)
        # Written as NAME.partial and renamed on close: NAME never holds an unfinished log.
        self.partial = _open_partial(self.path, overwrite=overwrite)
        self._compressed_rgb = compressed_rgb
        try:
            self._fh: IO[bytes] = self.partial.open("wb")
            self._mcap = Writer(self._fh, compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                                enable_crcs=True, enable_data_crcs=True)
            self._mcap.start(profile=PROFILE, library=LIBRARY)
            self._mcap.add_metadata(METADATA_NAME, dict(sorted(strings.items())))
            self._channels: dict[str, int] = {}
            self._sequence: dict[str, int] = {}
            schema_ids: dict[str, int] = {}
            topics = dict(PROTOBUF_TOPICS)
            if compressed_rgb:
                topics[RGB] = "foxglove.CompressedImage"
            for topic, name in sorted(topics.items()):
                if name not in schema_ids:
                    fds = build_file_descriptor_set(fx.MESSAGE_TYPES[name])
                    schema_ids[name] = self._mcap.register_schema(name, "protobuf",
                                                                  fds.SerializeToString())
                self._channels[topic] = self._mcap.register_channel(topic, "protobuf",
                                                                    schema_ids[name])
            for topic in sorted(set(JSON_SCHEMAS) | set(extra_topics)):
                sid = self._mcap.register_schema(JSON_SCHEMAS[topic]["title"], "jsonschema",
                                                 schema_bytes(topic))
                self._channels[topic] = self._mcap.register_channel(topic, "json", sid)
            # Metadata and channels are on disk before the first step.
            self._mcap.flush()  # type: ignore[no-untyped-call]
        except OSError as exc:  # a full disk or a vanished folder before the first step
            with suppress(OSError, AttributeError):
                self._fh.close()
            raise output_error(self.partial, exc) from None
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=16)  # batches of items
        self._pending: list[tuple[Any, ...]] = []  # items not yet handed to the writer thread
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._work, name="doraemon-log-writer", daemon=True)
        self._thread.start()

    # -- the caller's side ----------------------------------------------------------------
    def frame(self, obs: Observation) -> None:
        """Queue one observation: images, calibration, transforms and pose at ``obs.t_ns``."""
        self._put(("frame", obs), now=True)  # encoded while the caller's agent thinks

    def robot_frame(self, t_ns: int, pose: Pose, *,
                    rgb: np.ndarray | tuple[str, bytes] | None = None,
                    depth_mm: np.ndarray | None = None, intrinsics: CameraIntrinsics | None = None,
                    t_world_camera: np.ndarray | None = None) -> None:
        """Queue whatever a robot step has: the pose always, images and calibration if present
        (``rgb``: pixels, or a compressed frame's ``(format, bytes)`` for a writer made with
        ``compressed_rgb``)."""
        if rgb is not None and isinstance(rgb, tuple) != self._compressed_rgb:
            raise ValueError("robot_frame: a compressed frame (format, bytes) needs a writer made "
                             "with compressed_rgb=True, and pixels one made without")
        self._put(("robot", t_ns, pose, rgb, depth_mm, intrinsics, t_world_camera), now=True)

    def scene(self, t_ns: int, parts: list[Part], highlight: set[int]) -> None:
        self._put(("proto", SCENE, t_ns, fx.scene(t_ns, parts, highlight)))

    def image(self, topic: str, t_ns: int, rgb: np.ndarray) -> None:
        """Queue an extra RGB image (a GOAT goal image), lossless like the camera's."""
        self._put(("proto", topic, t_ns, fx.rgb_image(t_ns, rgb)))

    def log(self, t_ns: int, message: str, *, level: int = 2) -> None:
        self._put(("proto", LOG, t_ns, fx.log_line(t_ns, message, level=level)))

    def record(self, t_ns: int, record: Record) -> None:
        """Queue one of our records on its topic."""
        self._put(("json", record.TOPIC, t_ns, record.to_json()))

    def step(self, t_ns: int, record: Record, *, segmentation: np.ndarray | None = None,
             min_pixels: int = 50) -> None:
        """Queue a step record; with ``segmentation``, the writer thread fills its
        ``visible_objects`` (:func:`visible_ids`) off the caller's loop."""
        if segmentation is None:
            self.record(t_ns, record)
        else:
            self._put(("visible", record.TOPIC, t_ns, record.to_json(), segmentation, min_pixels))

    def end_step(self) -> None:
        """Finish the chunk and flush: everything queued so far becomes recoverable."""
        self._put(("flush",), now=True)

    def close(self) -> None:
        """Write the summary and indexes and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._hand_over()
        self._queue.put(_STOP)
        self._thread.join()
        try:
            if self._error is None:
                self._mcap.finish()  # type: ignore[no-untyped-call]
                self._fh.flush()
                os.fsync(self._fh.fileno())
        except OSError as exc:
            self._error = exc
        finally:
            try:
                self._fh.close()  # flushes what is buffered: a full disk may show only here
            except OSError as exc:
                self._error = self._error or exc
        if self._error is not None:
            raise _surfaced(self.partial, self._error)
        publish(self.partial, self.path)

    def abandon(self) -> None:
        """Stop writing without a summary (the file stays as a crash would leave it)."""
        if not self._closed:
            self._closed = True
            self._hand_over()
            self._queue.put(_STOP)
            self._thread.join()
            self._fh.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _put(self, item: tuple[Any, ...], *, now: bool = False) -> None:
        if self._error is not None:
            raise _surfaced(self.partial, self._error)
        if self._closed:
            raise RuntimeError(f"{self.path}: the log is closed")
        self._pending.append(item)
        if now:
            self._hand_over()

    def _hand_over(self) -> None:
        if self._pending:
            batch, self._pending = self._pending, []
            self._queue.put(batch)

    # -- the writer thread ----------------------------------------------------------------
    def _work(self) -> None:
        while True:
            batch = self._queue.get()
            if batch is _STOP:
                return
            for item in batch:
                if self._error is not None:
                    break
                try:
                    self._handle(item)
                except BaseException as exc:  # surfaced to the caller on its next call
                    self._error = exc

    def _add(self, topic: str, t_ns: int, data: bytes) -> None:
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        self._mcap.add_message(self._channels[topic], log_time=int(t_ns), data=data,
                               publish_time=int(t_ns), sequence=seq)

    def _handle(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "frame":
            obs: Observation = item[1]
            t = obs.t_ns
            self._add(RGB, t, fx.rgb_image(t, obs.rgb).SerializeToString())
            self._add(DEPTH, t, fx.raw_image(t, logged_mm(obs)).SerializeToString())
            if obs.segmentation is not None:
                seg = np.clip(obs.segmentation, 0, 65535).astype(np.uint16)
                self._add(SEGMENTATION, t, fx.raw_image(t, seg).SerializeToString())
            self._add(CALIBRATION, t, fx.calibration(t, obs.intrinsics).SerializeToString())
            self._add(TF, t, fx.transforms(t, obs.pose, obs.t_world_camera).SerializeToString())
            self._add(POSE, t, fx.pose_in_frame(t, obs.pose).SerializeToString())
        elif kind == "robot":
            _, t, pose, rgb, depth_mm, intr, t_wc = item
            if isinstance(rgb, tuple):  # a bag's own JPEG/PNG (format, bytes), as it came
                self._add(RGB, t, fx.image(t, rgb[1], rgb[0]).SerializeToString())
            elif rgb is not None:
                self._add(RGB, t, fx.rgb_image(t, rgb).SerializeToString())
            if depth_mm is not None:
                self._add(DEPTH, t, fx.raw_image(t, depth_mm).SerializeToString())
            if intr is not None:
                self._add(CALIBRATION, t, fx.calibration(t, intr).SerializeToString())
            self._add(TF, t, fx.transforms(t, pose, t_wc).SerializeToString())
            self._add(POSE, t, fx.pose_in_frame(t, pose).SerializeToString())
        elif kind == "proto":
            _, topic, t, msg = item
            self._add(topic, t, msg.SerializeToString())
        elif kind == "json":
            _, topic, t, payload = item
            self._add(topic, t, dumps(payload))
        elif kind == "visible":
            _, topic, t, payload, seg, min_pixels = item
            payload["visible_objects"] = visible_ids(seg, min_pixels)
            self._add(topic, t, dumps(payload))
        elif kind == "flush":
            self._mcap.flush()  # type: ignore[no-untyped-call]
