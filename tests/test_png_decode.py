"""RGB frames decoded in one compiled pass (zlib's inflate and the specification's filters,
the GIL released) give OpenCV's pixels: each of the five PNG filters, mixed rows, odd sizes,
OpenCV's own encodings of every level and strategy, and every golden frame; anything unusual
or damaged goes to OpenCV, which decides."""

from __future__ import annotations

import itertools
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from doraemon_replay import compiled
from doraemon_replay.log.reader import BadImage, EpisodeLog, decode_png

ROOT = Path(__file__).parents[1]
pytestmark = pytest.mark.skipif(not compiled.BUILT, reason="_kernels.c was not built here")


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _paeth(a: int, b: int, c: int) -> int:
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    return a if pa <= pb and pa <= pc else (b if pb <= pc else c)


def _filtered(img: np.ndarray, filters: list[int]) -> bytes:
    """The scanlines of an (H, W, 3) image, row y filtered with ``filters[y]``."""
    h, w, _ = img.shape
    rows = img.reshape(h, w * 3).astype(np.int64)
    out = bytearray()
    for y in range(h):
        f, row = filters[y], rows[y]
        up = rows[y - 1] if y else np.zeros_like(row)
        line = []
        for i in range(len(row)):
            a = int(row[i - 3]) if i >= 3 else 0
            b = int(up[i])
            c = int(up[i - 3]) if i >= 3 and y else 0
            pred = (0, a, b, (a + b) // 2, _paeth(a, b, c))[f]
            line.append((int(row[i]) - pred) % 256)
        out += bytes([f]) + bytes(line)
    return bytes(out)


def _png(img: np.ndarray, filters: list[int], *, interlace: int = 0, extra: bytes = b"",
         filter_byte: tuple[int, int] | None = None, split: int = 7) -> bytes:
    h, w, _ = img.shape
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, interlace)
    raw = bytearray(_filtered(img, filters))
    if filter_byte is not None:  # (row, value): a filter type byte set as given
        raw[filter_byte[0] * (3 * w + 1)] = filter_byte[1]
    data = zlib.compress(bytes(raw))
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + extra
            + _chunk(b"IDAT", data[:split]) + _chunk(b"IDAT", data[split:])
            + _chunk(b"IEND", b""))


# TIFF header, one IFD entry: Orientation (0x0112), SHORT, 1 value, 3 (rotate 180)
_EXIF_ROTATE_180 = (b"MM\x00*" + struct.pack(">I", 8) + struct.pack(">H", 1)
                    + struct.pack(">HHIHH", 0x0112, 3, 1, 3, 0) + struct.pack(">I", 0))


def _opencv(data: bytes) -> np.ndarray | None:
    """What OpenCV gives for an RGB PNG, read as decode_png reads one without the kernel."""
    if hasattr(cv2, "IMREAD_COLOR_RGB"):
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR_RGB)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)  # OpenCV before 4.10
    return None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _decodes_as_opencv(data: bytes, name: str) -> None:
    """decode_png gives OpenCV's pixels, or raises BadImage where OpenCV refuses the file."""
    want = _opencv(data)
    if want is None:
        with pytest.raises(BadImage):
            decode_png(data, rgb=True)
    else:
        assert np.array_equal(decode_png(data, rgb=True), want), name


def _compiled(data: bytes) -> np.ndarray | None:
    """The compiled pass alone (None where it leaves the PNG to OpenCV)."""
    kern = compiled.kernels()
    assert kern is not None
    w, h = struct.unpack(">II", data[16:24])
    out = np.empty((h, w, 3), np.uint8)
    return out if kern.png_rgb(data, h, w, out) else None


@pytest.mark.parametrize("seed", range(6))
def test_each_filter_and_mixed_rows_give_opencvs_pixels(seed):
    rng = np.random.default_rng(seed)
    for h, w in ((1, 1), (1, 7), (5, 1), (int(rng.integers(2, 24)), int(rng.integers(2, 30)))):
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        for f in range(5):
            data = _png(img, [f] * h, split=int(rng.integers(0, 40)))
            got = _compiled(data)
            assert got is not None and np.array_equal(got, img)
            assert np.array_equal(got, _opencv(data))
        mixed = [int(f) for f in rng.integers(0, 5, h)]
        data = _png(img, mixed, extra=_chunk(b"tEXt", b"k\x00v"))  # an ancillary chunk too
        assert np.array_equal(_compiled(data), img)
        assert np.array_equal(decode_png(data, rgb=True), img)


def test_opencvs_own_encodings_give_its_pixels():
    rng = np.random.default_rng(4)
    large = 0
    for t in range(24):
        h, w = int(rng.integers(1, 60)), int(rng.integers(1, 90))
        if t % 3 == 0:  # past 16 KB of scanlines libpng declares the whole 32 KB window
            h, w = int(rng.integers(60, 90)), int(rng.integers(100, 130))
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        if t % 2:
            img = (np.cumsum(img // 64, axis=1) % 256).astype(np.uint8)  # smooth: other filters
        for level in (0, 1, 6, 9):
            for strategy in range(5):
                ok, enc = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                                       [cv2.IMWRITE_PNG_COMPRESSION, level,
                                        cv2.IMWRITE_PNG_STRATEGY, strategy])
                data = enc.tobytes()
                got = _compiled(data)
                assert ok and np.array_equal(decode_png(data, rgb=True), img)
                # libpng declares a smaller window for small images: left to OpenCV
                small = data[41] >> 4 < 7  # the first IDAT's zlib header
                assert (got is None) if small else np.array_equal(got, img)
                large += not small
    assert large >= 8 * 20


def test_the_golden_frames_decode_as_opencv_decodes_them():
    seen = 0
    for path in sorted((ROOT / "fixtures").rglob("*.mcap")):
        with EpisodeLog(path) as log:
            for m in log.messages(["/camera/rgb"]):
                if m.schema != "foxglove.CompressedImage":
                    continue
                data = bytes(m.data.data)
                got = _compiled(data)
                assert got is not None and np.array_equal(got, _opencv(data))
                assert np.array_equal(decode_png(data, rgb=True), got)
                seen += 1
    assert seen > 20


def test_unusual_or_damaged_pngs_go_to_opencv():
    rng = np.random.default_rng(9)
    img = rng.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    good = _png(img, [4] * 6)
    bad_crc = bytearray(good)
    bad_crc[-20] ^= 1  # inside the last IDAT
    cut = zlib.compress(_filtered(img, [0] * 6))
    ihdr = _chunk(b"IHDR", struct.pack(">IIBBBBB", 5, 6, 8, 2, 0, 0, 0))
    cases = {
        "interlaced": _png(img, [0] * 6, interlace=1),
        "a CRC off": bytes(bad_crc),
        "cut short": good[:-30],
        "no IEND": good[:-12],
        "bytes after IEND": good + b"x",
        "a filter type of 5": _png(img, [0] * 6, filter_byte=(1, 5)),
        "an unknown critical chunk": _png(img, [0] * 6, extra=_chunk(b"ZZZZ", b"?")),
        "a stream cut short": b"\x89PNG\r\n\x1a\n" + ihdr + _chunk(b"IDAT", cut[:-9])
                              + _chunk(b"IEND", b""),
        "an IDAT after the stream": b"\x89PNG\r\n\x1a\n" + ihdr + _chunk(b"IDAT", cut)
                                    + _chunk(b"IDAT", b"\x00") + _chunk(b"IEND", b""),
        # A review's finds: OpenCV turns an image by its eXIf orientation, refuses chunk
        # names that are not letters and IDATs that do not come back to back.
        "an eXIf orientation": _png(img, [0] * 6, extra=_chunk(b"eXIf", _EXIF_ROTATE_180)),
        "a chunk name with a digit": _png(img, [0] * 6, extra=_chunk(b"ab1d", b"xx")),
        "IDATs apart": b"\x89PNG\r\n\x1a\n" + ihdr + _chunk(b"IDAT", cut[:10])
                       + _chunk(b"tEXt", b"k\x00v") + _chunk(b"IDAT", cut[10:])
                       + _chunk(b"IEND", b""),
        "an ICC profile": _png(img, [0] * 6, extra=_chunk(b"iCCP", b"p\x00\x00" + zlib.compress(b"x"))),
    }
    for name, data in cases.items():
        if len(data) >= 24:
            w, h = struct.unpack(">II", data[16:24])
            out = np.empty((h, w, 3), np.uint8)
            assert not compiled.kernels().png_rgb(data, h, w, out), name
        _decodes_as_opencv(data, name)
    kern = compiled.kernels()
    with pytest.raises(ValueError, match="png_rgb"):
        kern.png_rgb(good, 6, 5, np.empty(10, np.uint8))
    assert not kern.png_rgb(good, 5, 6, np.empty((5, 6, 3), np.uint8))  # not its size


def _stream_png(img: np.ndarray, stream: bytes, cuts: list[int]) -> bytes:
    """An Up-filtered PNG of ``img`` whose IDAT data is ``stream`` cut at ``cuts``."""
    h, w, _ = img.shape
    bounds = [0, *cuts, len(stream)]
    idats = b"".join(_chunk(b"IDAT", stream[a:b]) for a, b in itertools.pairwise(bounds))
    ihdr = _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    return b"\x89PNG\r\n\x1a\n" + ihdr + idats + _chunk(b"IEND", b"")


def test_the_zlib_header_and_check_split_anywhere_or_wrong():
    """The kernel inflates raw deflate and checks the zlib header and adler32 itself: split
    across IDATs anywhere they decode; a wrong one goes to OpenCV, which decides."""
    rng = np.random.default_rng(11)
    for h, w in ((1, 1), (3, 4), (40, 70), (200, 120)):  # adler32 over short and long runs
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        img[h // 2:] = img[h // 2]  # long runs as well as noise
        stream = zlib.compress(_filtered(img, [2] * h), 6)
        n = len(stream)
        for cuts in ([], [1], [2], [n - 1], [n - 2], [n - 4], [n - 5], [1, 2, n - 3, n - 1],
                     list(range(1, n))):  # every IDAT a single byte
            data = _stream_png(img, stream, cuts)
            assert np.array_equal(_compiled(data), img), (h, w, cuts)
        wrong = {
            # libpng holds a stream to the window its header declares (OpenCV refuses a
            # distance beyond it): those are OpenCV's to decide
            **{f"a {1 << (c + 8)}-byte window": bytes([c << 4 | 8, 31 - ((c << 4 | 8) << 8) % 31])
               + stream[2:] for c in (1, 2, 6)},
            "the adler32 off": stream[:-1] + bytes([stream[-1] ^ 1]),
            "no adler32": stream[:-4],
            "half an adler32": stream[:-2],
            "a byte after the adler32": stream + b"\x00",
            "check bits off": stream[:1] + bytes([stream[1] ^ 1]) + stream[2:],
            "not deflate": bytes([0x77]) + stream[1:],
            "a 64 KB window": bytes([0x88, 31 - (0x88 << 8) % 31]) + stream[2:],
            "a preset dictionary": bytes([0x78, 0xBB]) + stream[2:],
        }
        for name, bad in wrong.items():
            data = _stream_png(img, bad, [len(bad) // 2])
            assert _compiled(data) is None, name
            _decodes_as_opencv(data, name)


def test_images_past_opencvs_pixel_limit_are_left_to_it(monkeypatch):
    from doraemon_replay.log.reader import _opencv_pixel_limit

    monkeypatch.delenv("OPENCV_IO_MAX_IMAGE_PIXELS", raising=False)
    assert _opencv_pixel_limit() == 1 << 30
    monkeypatch.setenv("OPENCV_IO_MAX_IMAGE_PIXELS", "12")
    assert _opencv_pixel_limit() == 12
    monkeypatch.setenv("OPENCV_IO_MAX_IMAGE_PIXELS", "lots")
    assert _opencv_pixel_limit() == 0
    monkeypatch.setenv("OPENCV_IO_MAX_IMAGE_PIXELS", str(1 << 40))
    assert _opencv_pixel_limit() == 1 << 30


def test_switched_off_opencv_decodes(monkeypatch):
    img = np.random.default_rng(1).integers(0, 256, (4, 4, 3), dtype=np.uint8)
    data = _png(img, [1, 2, 3, 4])
    monkeypatch.setattr(compiled, "ENABLED", False)
    assert np.array_equal(decode_png(data, rgb=True), img)
