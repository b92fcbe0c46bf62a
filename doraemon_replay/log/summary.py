"""What opening a log reads (header, summary, metadata), parsed over bytes as ``mcap`` parses it.

``mcap``'s ``SeekingReader`` reads the summary section through a ``ReadDataStream``,
a few Python calls and a file ``read`` for every field (about 780 reads for one of our
logs): most of the cost of opening a log, which every verb pays once per log.
:func:`read_open` reads the header, the footer, the summary section and the named
metadata record in a few positioned reads and parses them with ``struct`` over the
bytes, building the very records ``mcap`` builds (the same dataclasses, the same dict
orders).

It reads only a file laid out as ``mcap`` reads it without surprise: every record whole
inside the file, every field inside its record, only the records a summary holds,
strings that are UTF-8. On anything else (a truncated or garbled file, an unknown
opcode, no summary section) it returns None, and the caller runs ``mcap``'s own reader,
so a damaged or odd file gives exactly ``mcap``'s results and errors. Like ``mcap``,
it does not check the footer's summary CRC.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable
from dataclasses import dataclass

from mcap.opcode import Opcode
from mcap.records import (
    AttachmentIndex,
    Channel,
    ChunkIndex,
    Header,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.summary import Summary

MAGIC = b"\x89MCAP0\r\n"
RECORD_SIZE_LIMIT = 4 * 2**30  # SeekingReader's default: a longer record is its error
HEAD_BYTES = 16384  # the magic, the header and our metadata record (~9 KB) in one read
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, crc
_FOOTER_LENGTH = _FOOTER.size - 9
_TAIL = _FOOTER.size + len(MAGIC)
_RECORD = struct.Struct("<BQ")  # opcode, length
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_ID_VALUE = struct.Struct("<HQ")  # a channel id and its offset or count
_ID_LENGTH = struct.Struct("<HI")  # a schema's id, its name's length
_CHANNEL = struct.Struct("<HHI")  # id, schema id, topic length
_U64_U32 = struct.Struct("<QI")  # a chunk index's message index length, compression length
_CHUNK_INDEX = struct.Struct("<QQQQI")  # start, end, chunk offset, chunk length, map length
_CHUNK_SIZES = struct.Struct("<QQ")  # compressed size, uncompressed size
_ATTACHMENT_INDEX = struct.Struct("<QQQQQ")  # offset, length, log time, create time, size
_METADATA_INDEX = struct.Struct("<QQ")  # offset, length
_STATISTICS = struct.Struct("<QHIIIIQQI")
_SUMMARY_OFFSET_SIZE = 17  # what mcap reads of one: opcode, group start, group length


class _Unusual(Exception):
    """Something in the file that ``mcap``'s own reader must read (or reject)."""


@dataclass(frozen=True)
class Opened:
    """What :func:`read_open` read, as ``mcap`` reads it."""

    header: Header
    summary: Summary
    metadata: dict[str, str] | None  # the named metadata record's map; None without one


def read_open(fd: int, size: int, metadata_name: str) -> Opened | None:
    """The header, summary and ``metadata_name`` metadata of the open MCAP file ``fd``
    (``size`` bytes), equal to what ``SeekingReader``'s ``get_header``, ``get_summary`` and
    ``iter_metadata`` (up to the first record of that name) return; None when the file
    holds anything those might read differently or reject."""
    try:
        return _read_open(fd, size, metadata_name)
    except (_Unusual, UnicodeDecodeError, struct.error):
        return None


def read_summary(fd: int, size: int) -> Summary | None:
    """The summary of the open MCAP file ``fd``, equal to ``SeekingReader.get_summary()``'s;
    None when the file holds anything it might read differently or reject (or no summary)."""
    try:
        return _summary(fd, size, b"")
    except (_Unusual, UnicodeDecodeError, struct.error):
        return None


def _read_open(fd: int, size: int, metadata_name: str) -> Opened:
    head = _pread(fd, min(HEAD_BYTES, size), 0)
    header = _header(head)
    summary = _summary(fd, size, head)
    metadata = None
    for index in summary.metadata_indexes:  # in order, as iter_metadata reads them
        name, values = _metadata(fd, size, head, index.offset)
        if name == metadata_name:
            metadata = values
            break
    return Opened(header, summary, metadata)


def _pread(fd: int, n: int, offset: int) -> bytes:
    data = os.pread(fd, n, offset)
    if len(data) != n:
        raise _Unusual("short read")
    return data


def _at(fd: int, head: bytes, n: int, offset: int) -> bytes:
    """``n`` bytes at ``offset``: from the head already read when it holds them."""
    if offset + n <= len(head):
        return head[offset:offset + n]
    return _pread(fd, n, offset)


def _record_bounds(buf: bytes, pos: int, end: int) -> tuple[int, int, int]:
    """(opcode, body start, body end) of the record at ``pos``, which must end by ``end``."""
    if pos + 9 > end:
        raise _Unusual("record head")
    opcode, length = _RECORD.unpack_from(buf, pos)
    if length > RECORD_SIZE_LIMIT or pos + 9 + length > end:
        raise _Unusual("record length")
    return opcode, pos + 9, pos + 9 + length


def _string(buf: bytes, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _Unusual("string length")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise _Unusual("string")
    return str(buf[pos:pos + n], "utf-8"), pos + n


def _string_map(buf: bytes, pos: int, end: int) -> tuple[dict[str, str], int]:
    """A length-prefixed map of strings; a pair that crosses its end is unusual (mcap would
    read on past it)."""
    if pos + 4 > end:
        raise _Unusual("map length")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    stop = pos + n
    if stop > end:
        raise _Unusual("map")
    out: dict[str, str] = {}
    while pos < stop:
        key, pos = _string(buf, pos, stop)
        out[key], pos = _string(buf, pos, stop)
    return out, stop


def _id_map(buf: bytes, pos: int, end: int) -> tuple[dict[int, int], int]:
    """A length-prefixed map of channel id to a u64 (10 bytes a pair)."""
    if pos + 4 > end:
        raise _Unusual("map length")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if n % _ID_VALUE.size or pos + n > end:
        raise _Unusual("map")
    return dict(_ID_VALUE.iter_unpack(buf[pos:pos + n])), pos + n


def _fixed(layout: struct.Struct, buf: bytes, pos: int, end: int) -> tuple[int, ...]:
    if pos + layout.size > end:
        raise _Unusual("fields")
    return layout.unpack_from(buf, pos)


def _header(head: bytes) -> Header:
    if head[:len(MAGIC)] != MAGIC:
        raise _Unusual("magic")
    opcode, pos, end = _record_bounds(head, len(MAGIC), len(head))
    if opcode != Opcode.HEADER:
        raise _Unusual("no header first")
    profile, pos = _string(head, pos, end)
    library, pos = _string(head, pos, end)
    return Header(profile, library)


def _summary(fd: int, size: int, head: bytes) -> Summary:
    if size < len(MAGIC) + _TAIL:
        raise _Unusual("too short")
    footer_at = size - _TAIL
    tail = _at(fd, head, _TAIL, footer_at)
    opcode, length, summary_start, _, _ = _FOOTER.unpack_from(tail)
    if opcode != Opcode.FOOTER or length != _FOOTER_LENGTH or tail[_FOOTER.size:] != MAGIC:
        raise _Unusual("footer")
    if summary_start == 0 or not len(MAGIC) < summary_start <= footer_at:
        raise _Unusual("no summary section")  # mcap returns None, or reads elsewhere
    buf = _at(fd, head, footer_at - summary_start, summary_start)
    summary = Summary()
    pos, end = 0, len(buf)
    record, parsers = _RECORD.unpack_from, _SUMMARY_RECORDS
    while pos < end:  # the records up to the footer, each whole and known
        if pos + 9 > end:
            raise _Unusual("record head")
        opcode, length = record(buf, pos)
        stop = pos + 9 + length
        if stop > end or length > RECORD_SIZE_LIMIT:
            raise _Unusual("record length")
        parse = parsers.get(opcode)
        if parse is None:
            raise _Unusual(f"opcode {opcode} in the summary")
        parse(summary, buf, pos + 9, stop)  # fields past ``stop`` raise; fewer: padding
        pos = stop
    return summary


def _schema(summary: Summary, buf: bytes, pos: int, end: int) -> None:
    # Inlined (no helper calls): the schemas and channels are most of a summary's records.
    if pos + 6 > end:
        raise _Unusual("schema")
    sid, n = _ID_LENGTH.unpack_from(buf, pos)
    pos += 6
    stop = pos + n
    if stop + 4 > end:
        raise _Unusual("schema name")
    name = str(buf[pos:stop], "utf-8")
    (n,) = _U32.unpack_from(buf, stop)
    pos = stop + 4
    stop = pos + n
    if stop + 4 > end:
        raise _Unusual("schema encoding")
    encoding = str(buf[pos:stop], "utf-8")
    (n,) = _U32.unpack_from(buf, stop)
    pos = stop + 4
    stop = pos + n
    if stop > end:
        raise _Unusual("schema data")
    summary.schemas[sid] = Schema(sid, buf[pos:stop], encoding, name)


def _channel(summary: Summary, buf: bytes, pos: int, end: int) -> None:
    if pos + 8 > end:
        raise _Unusual("channel")
    cid, schema_id, n = _CHANNEL.unpack_from(buf, pos)
    pos += 8
    stop = pos + n
    if stop + 4 > end:
        raise _Unusual("channel topic")
    topic = str(buf[pos:stop], "utf-8")
    (n,) = _U32.unpack_from(buf, stop)
    pos = stop + 4
    stop = pos + n
    if stop > end:
        raise _Unusual("channel encoding")
    encoding = str(buf[pos:stop], "utf-8")
    metadata, _ = _string_map(buf, stop, end)
    summary.channels[cid] = Channel(cid, topic, encoding, metadata, schema_id)


def _chunk_index(summary: Summary, buf: bytes, pos: int, end: int) -> None:
    if pos + _CHUNK_INDEX.size > end:
        raise _Unusual("chunk index")
    start, stop, offset, length, n = _CHUNK_INDEX.unpack_from(buf, pos)
    pos += _CHUNK_INDEX.size
    if n % _ID_VALUE.size or pos + n + _U64_U32.size > end:
        raise _Unusual("chunk index offsets")
    offsets = dict(_ID_VALUE.iter_unpack(buf[pos:pos + n]))
    pos += n
    index_length, n = _U64_U32.unpack_from(buf, pos)
    pos += _U64_U32.size
    if pos + n + _CHUNK_SIZES.size > end:
        raise _Unusual("chunk index compression")
    compression = str(buf[pos:pos + n], "utf-8")
    compressed, uncompressed = _CHUNK_SIZES.unpack_from(buf, pos + n)
    summary.chunk_indexes.append(ChunkIndex(length, offset, compression, compressed, stop,
                                            index_length, offsets, start, uncompressed))


def _attachment_index(summary: Summary, buf: bytes, pos: int, end: int) -> None:
    offset, length, log_time, create_time, data_size = _fixed(_ATTACHMENT_INDEX, buf, pos, end)
    name, pos = _string(buf, pos + _ATTACHMENT_INDEX.size, end)
    media_type, pos = _string(buf, pos, end)
    summary.attachment_indexes.append(AttachmentIndex(
        offset=offset, length=length, log_time=log_time, create_time=create_time,
        data_size=data_size, name=name, media_type=media_type))


def _metadata_index(summary: Summary, buf: bytes, pos: int, end: int) -> None:
    offset, length = _fixed(_METADATA_INDEX, buf, pos, end)
    name, pos = _string(buf, pos + _METADATA_INDEX.size, end)
    summary.metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))


def _statistics(summary: Summary, buf: bytes, pos: int, end: int) -> None:
    (messages, schemas, channels, attachments, metadata, chunks, start, stop,
     _) = _fixed(_STATISTICS, buf, pos, end)
    counts, pos = _id_map(buf, pos + _STATISTICS.size - 4, end)
    summary.statistics = Statistics(
        attachment_count=attachments, channel_count=channels, channel_message_counts=counts,
        chunk_count=chunks, message_count=messages, message_end_time=stop,
        message_start_time=start, metadata_count=metadata, schema_count=schemas)


def _summary_offset(summary: Summary, buf: bytes, pos: int, end: int) -> None:
    """Read and dropped by mcap's summary; one shorter than mcap reads would shift it."""
    if pos + _SUMMARY_OFFSET_SIZE > end:
        raise _Unusual("summary offset")


_SUMMARY_RECORDS: dict[int, Callable[[Summary, bytes, int, int], None]] = {
    Opcode.SCHEMA: _schema,
    Opcode.CHANNEL: _channel,
    Opcode.CHUNK_INDEX: _chunk_index,
    Opcode.ATTACHMENT_INDEX: _attachment_index,
    Opcode.METADATA_INDEX: _metadata_index,
    Opcode.STATISTICS: _statistics,
    Opcode.SUMMARY_OFFSET: _summary_offset,
}


def _metadata(fd: int, size: int, head: bytes, offset: int) -> tuple[str, dict[str, str]]:
    """The (name, map) of the metadata record at ``offset``."""
    if offset + 9 > size:
        raise _Unusual("metadata offset")
    opcode, length = _RECORD.unpack(_at(fd, head, 9, offset))
    if opcode != Opcode.METADATA or length > RECORD_SIZE_LIMIT or offset + 9 + length > size:
        raise _Unusual("metadata record")
    buf = _at(fd, head, length, offset + 9)
    name, pos = _string(buf, 0, length)
    values, pos = _string_map(buf, pos, length)
    return name, values
