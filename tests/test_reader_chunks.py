"""The reader's chunk path: a chunk record read as ``mcap`` reads it, decompressed into
reused buffers that are never overwritten while a view of them lives, CRC-checked with
the same values as zlib's, its JSON records decoded from views as ``json.loads`` decodes
bytes."""

from __future__ import annotations

import io
import json
import os
import zlib
from pathlib import Path
from typing import Any

import pytest
from mcap.data_stream import ReadDataStream
from mcap.records import Chunk

from doraemon_replay.log import reader as rd
from doraemon_replay.log.validate import BadRecord

GOLDEN = sorted(Path(__file__).resolve().parent.parent.glob("fixtures/golden*/*.mcap"))
GOLDEN_1_2 = next(p for p in GOLDEN if p.parent.name == "golden-1.2")


def _bodies(path: Path) -> list[bytes]:
    with rd.EpisodeLog(path) as log:
        offsets = sorted(c.chunk_start_offset for c in log.summary.chunk_indexes)
    data = path.read_bytes()
    out = []
    for offset in offsets:
        _, length = rd._RECORD_HEAD.unpack_from(data, offset)
        start = offset + rd._RECORD_HEAD.size
        out.append(data[start:start + length])
    return out


def _fields(chunk: Chunk) -> tuple[Any, ...]:
    return (chunk.message_start_time, chunk.message_end_time, chunk.uncompressed_size,
            chunk.uncompressed_crc, chunk.compression, bytes(chunk.data))


def _theirs(body: bytes) -> tuple[Any, ...] | str:
    try:
        return _fields(Chunk.read(ReadDataStream(io.BytesIO(body))))
    except rd.READ_ERRORS:
        return "raises"


def _ours(body: bytes) -> tuple[Any, ...] | str:
    try:
        return _fields(rd.chunk_record(body))
    except rd.READ_ERRORS:
        return "raises"


def test_a_chunk_record_reads_as_mcap_reads_it_whole_or_cut() -> None:
    bodies = [b for path in GOLDEN for b in _bodies(path)]
    assert len(bodies) > 10
    for body in bodies:
        assert _ours(body) == _theirs(body) != "raises"
    body = bodies[len(bodies) // 2]
    for cut in [0, 1, 8, 31, 32, 36, 39, 40, 41, 44, 45, 100, len(body) // 2, len(body) - 1]:
        assert _ours(body[:cut]) == _theirs(body[:cut]), cut
    # a compression name that is not UTF-8, or longer than the record
    for name_length in (b"\x04\x00\x00\x00", b"\xff\xff\x00\x00"):
        odd = body[:28] + name_length + b"\xff\xfe\xfd\xfc" + body[36:]
        assert _ours(odd) == _theirs(odd)


def test_messages_match_breakup_chunk_and_a_live_view_is_never_overwritten() -> None:
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import breakup_chunk

    bodies = _bodies(GOLDEN[0])
    kept = rd.chunk_messages(rd.chunk_record(bodies[1]), None)
    copies = [bytes(m.data) for m in kept]
    assert kept and all(isinstance(m.data, memoryview) and m.data.readonly for m in kept)
    for _ in range(3):  # more chunks than the pool keeps buffers, each dropped at once
        for body in bodies:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
            theirs = [m for m in breakup_chunk(chunk, validate_crc=True)
                      if isinstance(m, McapMessage)]
            assert rd.chunk_messages(rd.chunk_record(body), None) == theirs
    assert [bytes(m.data) for m in kept] == copies


def test_a_buffer_is_reused_once_no_view_of_it_lives() -> None:
    pool = rd._Buffers()
    first = pool.view(1000)
    held = first[10:20]
    owner = first.obj
    del first
    second = pool.view(1000)
    assert second.obj is not owner  # a slice of the first still views it
    del held
    third = pool.view(900)
    assert third.obj is owner and len(third) == 900  # free again: reused, no new buffer
    del second, third
    many = [pool.view(10) for _ in range(rd._Buffers.KEEP + 3)]
    assert len({id(v.obj) for v in many}) == len(many)  # all in use: each its own
    assert len(pool._kept) == rd._Buffers.KEEP


def test_a_damaged_zstd_chunk_is_one_clear_error() -> None:
    body = bytearray(_bodies(GOLDEN[0])[1])
    chunk = rd.chunk_record(bytes(body))
    assert chunk.compression == "zstd"
    short = Chunk(compression="zstd", data=chunk.data, message_start_time=0, message_end_time=0,
                  uncompressed_crc=0, uncompressed_size=chunk.uncompressed_size + 5)
    with pytest.raises(rd.READ_ERRORS):
        rd.chunk_messages(short, None)
    cut = Chunk(compression="zstd", data=chunk.data[:len(chunk.data) // 2], message_start_time=0,
                message_end_time=0, uncompressed_crc=0, uncompressed_size=chunk.uncompressed_size)
    with pytest.raises(rd.READ_ERRORS):
        rd.chunk_messages(cut, None)


def test_the_crc_is_zlibs() -> None:
    data = os.urandom(1 << 20)
    for part in (b"", data[:1], data[:1000], data, memoryview(data)[3:70001]):
        assert rd.crc32(part) == zlib.crc32(part)


@pytest.mark.parametrize("raw", [b'{"a": 1.5, "b": [1, 2]}', b'{"a": "\xed\xa0\x80"}',
                                 b'\xef\xbb\xbf{"a": 1}', '{"a": 1}'.encode("utf-16-le"),
                                 '{"a": 1}'.encode("utf-16"), b"{", b"{\xff}", b"{}", b"[1]",
                                 b"", b"{\x00", b'{"a": NaN}'])
def test_a_record_decodes_from_a_view_as_from_bytes(raw: bytes) -> None:
    def not_a_number(token: str) -> Any:
        raise ValueError(token)

    # The oracle is strict JSON (RFC 8259), as the records are written: UTF-8 without a byte
    # order mark or a lone surrogate, no NaN or Infinity (json.loads of bytes allows all four).
    try:
        expected: Any = json.loads(raw.decode("utf-8"), parse_constant=not_a_number)
    except (UnicodeDecodeError, ValueError):
        expected = BadRecord
    for data in (raw, memoryview(raw), memoryview(b"xx" + raw)[2:]):
        if expected is BadRecord:
            with pytest.raises(BadRecord, match=r"not JSON|not a finite number"):
                rd.json_record(Path("x.mcap"), "/t", data, 0)
        else:
            assert rd.json_record(Path("x.mcap"), "/t", data, 0) == expected


def _old_decode_png(data: bytes, *, rgb: bool) -> Any:
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if not rgb or img is None:
        return img
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return np.ascontiguousarray(img[..., ::-1])


def _with_trns(png: bytes) -> bytes:
    body = b"tRNS" + bytes([0, 7, 0, 8, 0, 9])
    chunk = (6).to_bytes(4, "big") + body + zlib.crc32(body).to_bytes(4, "big")
    return png[:33] + chunk + png[33:]  # right after the IHDR


def test_a_compressed_frame_decodes_to_the_same_pixels_straight_to_rgb() -> None:
    """A 1.0-1.2 log's PNG frames (and any plain RGB PNG or JPEG) decode to the pixels the
    1.2 reader gave; anything else with ``rgb`` is 8-bit RGB, as the agent takes it."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    img[:4, :4] = (9, 8, 7)  # the colour the tRNS below makes transparent
    pngs = {name: cv2.imencode(".png", a)[1].tobytes() for name, a in {
        "rgb": img, "rgba": np.dstack([img, img[..., 0]]), "gray": img[..., 0],
        "rgb16": img.astype(np.uint16) * 257, "gray16": img[..., 0].astype(np.uint16) * 3}.items()}
    pngs["rgb+tRNS"] = _with_trns(pngs["rgb"])
    pngs["jpeg"] = cv2.imencode(".jpg", img)[1].tobytes()
    with rd.EpisodeLog(GOLDEN_1_2) as log:
        from doraemon_replay.log.schema import RGB

        pngs |= {f"golden{i}": m.data.data for i, m in enumerate(log.messages([RGB])) if i < 3}
    for name, png in pngs.items():
        old = _old_decode_png(png, rgb=False)
        assert np.array_equal(rd.decode_compressed(png, rgb=False), old), name
        new = rd.decode_compressed(png, rgb=True)
        assert new.dtype == np.uint8 and new.shape == (*old.shape[:2], 3), name
        if name in ("rgb", "jpeg") or name.startswith("golden"):
            assert np.array_equal(new, _old_decode_png(png, rgb=True)), name
    with pytest.raises(rd.BadImage):
        rd.decode_compressed(pngs["rgb"][:200], rgb=True)
