"""The fast open path (:mod:`doraemon_replay.log.summary`) reads exactly what ``mcap`` reads.

On every log under ``fixtures/`` and on MCAP files ``mcap``'s own writer lays out
otherwise (attachments, several metadata records, no chunks, no summary), the header,
summary and metadata it reads equal ``mcap``'s, record for record and in the same
order. On truncated and garbled copies it either reads what ``mcap`` reads (the damage
is in bytes no record structure depends on) or declines, and ``EpisodeLog`` then gives
``mcap``'s own result or error, the same as with the fast path switched off.
"""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import SeekingReader
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

import doraemon_replay.log.reader as reader
from doraemon_replay.log.errors import LogError
from doraemon_replay.log.schema import METADATA_NAME
from doraemon_replay.log.summary import Opened, read_open, read_summary

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = sorted((ROOT / "fixtures").rglob("*.mcap"))


def summary_view(summary: Summary | None) -> Any:
    """Everything a Summary holds, orders included (its records are dataclasses; the
    repr adds the order of the dicts inside them)."""
    if summary is None:
        return None
    parts = (summary.statistics, list(summary.schemas.items()), list(summary.channels.items()),
             summary.chunk_indexes, summary.attachment_indexes, summary.metadata_indexes)
    return parts, repr(parts)


def mcap_open(data: bytes) -> tuple[str, Any]:
    """What EpisodeLog's open read with mcap alone: ("ok", (header, summary, metadata)) or
    ("error", (type, message))."""
    try:
        mcap = SeekingReader(io.BytesIO(data), validate_crcs=True)
        header = mcap.get_header()
        summary = mcap.get_summary()
        raw = None
        for record in mcap.iter_metadata():
            if record.name == METADATA_NAME:
                raw = dict(record.metadata)
                break
    except Exception as exc:  # any error is an outcome to compare
        return "error", (type(exc), str(exc))
    return "ok", (header, summary_view(summary), raw)


def fast_open(path: Path) -> Opened | None:
    with path.open("rb") as fh:
        return read_open(fh.fileno(), os.fstat(fh.fileno()).st_size, METADATA_NAME)


def check_same(path: Path) -> bool:
    """Assert the fast read of ``path`` is mcap's or declines; True when it read."""
    fast = fast_open(path)
    if fast is None:
        return False
    kind, value = mcap_open(path.read_bytes())
    assert kind == "ok", f"{path}: fast read where mcap raises {value}"
    assert (fast.header, summary_view(fast.summary), fast.metadata) == value
    return True


def synthetic(path: Path, *, chunked: bool = True, summary: bool = True) -> Path:
    """An MCAP with what our logs lack: attachments, two metadata records (another tool's
    first), channel metadata, a schemaless channel, lz4 or no chunks."""
    with path.open("wb") as fh:
        w = Writer(fh, use_chunking=chunked, compression=CompressionType.LZ4, chunk_size=200,
                   use_summary_offsets=summary, use_statistics=summary)
        w.start(profile="x-test", library="synthetic é")
        sid = w.register_schema("a.Schema", "jsonschema", b'{"type":"object"}')
        cids = [w.register_channel("/a", "json", sid, {"k": "v", "é": ""}),
                w.register_channel("/b", "raw", 0)]
        for t in range(40):
            w.add_message(cids[t % 2], log_time=t * 10, data=b"{}" * t, publish_time=t)
        w.add_attachment(create_time=1, log_time=2, name="calib.yaml", media_type="text/yaml",
                         data=b"k: 1\n")
        w.add_metadata("other.tool", {"a": "b"})
        w.add_metadata(METADATA_NAME, {"schema_version": "1.2", "z": "y", "a": ""})
        w.finish()
    return path


def test_fixtures_read_as_mcap_reads_them() -> None:
    assert FIXTURES, "no fixture logs"
    for path in FIXTURES:
        assert check_same(path), f"{path}: the fast path declined a well-formed log"
        with path.open("rb") as fh:
            fast = read_summary(fh.fileno(), os.fstat(fh.fileno()).st_size)
            assert summary_view(fast) == summary_view(SeekingReader(fh).get_summary())


@pytest.mark.parametrize("chunked", [True, False])
def test_other_layouts_read_as_mcap_reads_them(tmp_path: Path, chunked: bool) -> None:
    path = synthetic(tmp_path / "s.mcap", chunked=chunked)
    assert check_same(path)
    fast = fast_open(path)
    assert fast is not None and fast.metadata == {"schema_version": "1.2", "z": "y", "a": ""}
    assert len(fast.summary.attachment_indexes) == 1 and len(fast.summary.metadata_indexes) == 2
    assert bool(fast.summary.chunk_indexes) == chunked


def test_no_summary_section_is_left_to_mcap(tmp_path: Path) -> None:
    path = tmp_path / "bare.mcap"
    with path.open("wb") as fh:
        w = Writer(fh, use_chunking=False, use_summary_offsets=False, use_statistics=False)
        w.start()
        w.finish()
    data = bytearray(path.read_bytes())
    struct.pack_into("<Q", data, len(data) - 37 + 9, 0)  # the footer's summary start
    path.write_bytes(bytes(data))
    assert fast_open(path) is None
    assert mcap_open(bytes(data))[0] == "ok"


def mutations(data: bytes) -> Iterator[tuple[str, bytes]]:
    """Truncated and garbled copies of ``data``: cuts and byte flips over the summary, the
    footer, the header and the metadata (spread evenly; deterministic)."""
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 37 + 9)
    size = len(data)
    cuts = {*range(size - 60, size), *range(0, 120, 7), *range(40, 9000, 401),
            *range(summary_start - 20, size, max(1, (size - summary_start) // 150))}
    for cut in sorted(c for c in cuts if 0 <= c < size):
        yield f"cut at {cut}", data[:cut]
    flips = {*range(size - 45, size), *range(8, 60), *range(46, 9000, 397),
             *range(summary_start - 2, size, max(1, (size - summary_start) // 250))}
    for at in sorted(f for f in flips if 0 <= f < size):
        for value in (0x00, 0xFF, data[at] ^ 0x80):
            if value != data[at]:
                yield f"byte {at} set to {value:#x}", data[:at] + bytes([value]) + data[at + 1:]


@pytest.mark.parametrize("path", FIXTURES[:3] + FIXTURES[-1:], ids=lambda p: p.name[:20])
def test_damaged_copies_read_as_mcap_or_fall_back(tmp_path: Path, path: Path) -> None:
    target = tmp_path / "copy.mcap"
    read = declined = 0
    for what, data in mutations(path.read_bytes()):
        target.write_bytes(data)
        try:
            if check_same(target):
                read += 1
            else:
                declined += 1
        except AssertionError as exc:
            raise AssertionError(f"{path.name}, {what}: {exc}") from None
    # Both paths taken: flips inside strings and payloads read fast, structure falls back.
    assert read > 50 and declined > 200


def log_outcome(path: Path) -> tuple[str, Any]:
    try:
        with reader.EpisodeLog(path) as log:
            return "ok", (summary_view(log.summary), log.raw_metadata, log.topics())
    except LogError as exc:
        return type(exc).__name__, str(exc)


def test_episode_log_gives_what_it_gave_without_the_fast_path(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = FIXTURES[0]
    cases = [("whole", path.read_bytes())]
    cases += [c for i, c in enumerate(mutations(path.read_bytes())) if i % 9 == 0]
    target = tmp_path / path.name
    outcomes = []
    for what, data in cases:
        target.write_bytes(data)
        fast = log_outcome(target)
        with monkeypatch.context() as m:
            m.setattr(reader, "read_open", lambda *a: None)
            slow = log_outcome(target)
        assert fast == slow, what
        outcomes.append(fast[0])
    assert outcomes[0] == "ok" and {"DamagedLog", "NotOurLog"} <= set(outcomes)


def test_another_tools_file_is_refused_as_before(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "bag.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="rosbag2")
        w.add_metadata("rosbag2", {"serialized_metadata": ""})
        w.finish()
    assert fast_open(path) is not None
    fast = log_outcome(path)
    monkeypatch.setattr(reader, "read_open", lambda *a: None)
    assert fast == log_outcome(path)
    assert fast[0] == "NotOurLog" and "'ros2'" in fast[1] and "import-ros2" in fast[1]
