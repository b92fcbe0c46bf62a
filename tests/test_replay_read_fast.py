"""The replay read path's shortcuts give exactly what the plain versions give: frames hashed
ahead on the decoding threads, the RGB channel swap, depth in metres, the prefetch pools."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from doraemon_replay.log.reader import decode_compressed
from doraemon_replay.numeric.quantize import DEPTH_SCALE_MM, mm_to_depth
from doraemon_replay.runtime.executor import prefetch
from doraemon_replay.vlm.keys import FrameHashes, Prehashed, image_hash, prehash


def test_a_prehashed_frame_keys_as_if_hashed_in_place_and_only_that_array_object():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, size=(360, 640, 3), dtype=np.uint8)
    pre = prehash(frame)
    assert pre.digest == image_hash(frame)
    hashes = FrameHashes()
    hashes.put(pre, 3)
    assert hashes.get(frame, 3) == image_hash(frame)
    # The entry is the one handed in, tied to that very array and step: a marked digest
    # shows which calls take it and which hash the pixels themselves.
    hashes.put(Prehashed(frame, "taken from the entry", None), 5)
    assert hashes.get(frame, 5) == "taken from the entry"
    assert hashes.get(frame.copy(), 5) == image_hash(frame)  # a copy: hashed
    assert hashes.get(frame, 6) == image_hash(frame)  # a later step: hashed again


def test_a_drawn_copy_of_a_prehashed_frame_hashes_as_itself():
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, size=(37, 21, 3), dtype=np.uint8)
    hashes = FrameHashes()
    hashes.put(prehash(frame), 2)
    drawn = frame.copy()
    drawn[30] = 255 - drawn[30]
    hashes.derived(drawn, frame)
    assert hashes.get(drawn, 2) == image_hash(drawn)


def test_prehash_of_an_array_the_block_hash_cannot_take():
    view = np.arange(60, dtype=np.uint8).reshape(6, 10)[:, ::2]  # not C-contiguous
    pre = prehash(view)
    assert pre.states is None and pre.digest == image_hash(view)


def test_depth_in_metres_is_the_two_step_float32_division_for_every_16_bit_value():
    mm = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    old = (np.asarray(mm, dtype=np.float32) / np.float32(DEPTH_SCALE_MM)).astype(np.float32)
    new = mm_to_depth(mm)
    assert new.dtype == np.float32 and new.shape == mm.shape
    np.testing.assert_array_equal(new.view(np.uint32), old.view(np.uint32))
    strided = mm[:, ::3]  # a row-padded raw image is a strided view
    np.testing.assert_array_equal(mm_to_depth(strided), old[:, ::3])


@pytest.mark.parametrize("shape", [(9, 7, 3), (9, 7, 4), (9, 7)])
def test_rgb_decoding_gives_rgb8_with_the_channels_swapped_exactly(shape):
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, size=shape, dtype=np.uint8)
    ok, png = cv2.imencode(".png", img)
    assert ok
    out = decode_compressed(png.tobytes(), rgb=True)
    bgr = np.dstack([img] * 3) if img.ndim == 2 else img[..., :3]
    expected = np.ascontiguousarray(bgr[..., ::-1])
    assert out.flags.c_contiguous and out.dtype == expected.dtype
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(decode_compressed(png.tobytes(), rgb=False), img)


def test_prefetch_keeps_order_and_stops_early():
    assert list(prefetch(lambda x: x * x, iter(range(50)))) == [x * x for x in range(50)]
    taken = []
    for y in prefetch(lambda x: x + 1, iter(range(100)), ahead=3):
        taken.append(y)
        if len(taken) == 5:
            break
    assert taken == [1, 2, 3, 4, 5]
    assert list(prefetch(str, [])) == []


def test_prefetch_on_its_own_pool_maps_in_place():
    def inner(x: int) -> tuple[int, str]:
        # Called on the pool's thread: a nested prefetch must not wait on its own pool.
        nested = list(prefetch(lambda y: y * 2, iter(range(x)), threads=1, name="test-pool"))
        return sum(nested), threading.current_thread().name

    out = list(prefetch(inner, iter(range(6)), threads=1, name="test-pool"))
    assert [s for s, _ in out] == [sum(2 * y for y in range(x)) for x in range(6)]
    assert all(name.startswith("test-pool_") for _, name in out)


def test_prefetch_raises_a_task_error_in_its_place():
    def fn(x: int) -> int:
        if x == 3:
            raise ValueError("three")
        return x

    got = []
    with pytest.raises(ValueError, match="three"):
        for y in prefetch(fn, iter(range(10))):
            got.append(y)
    assert got == [0, 1, 2]


def test_prefetch_submits_the_next_item_before_handing_a_result_on():
    # The pool must work while the caller does: when the caller holds result k, the items
    # after it are already submitted (up to ``ahead`` in flight), even when result k was
    # ready before the caller asked (handing it on with the queue empty idled the pool).
    pulled: list[int] = []

    def items() -> Iterator[int]:
        for i in range(12):
            pulled.append(i)
            yield i

    for k, y in enumerate(prefetch(lambda x: x, items(), ahead=3, threads=1)):
        assert y == k
        time.sleep(0.002)  # every result is ready long before the caller asks again
        if k >= 1:
            assert len(pulled) >= min(12, k + 4), (k, pulled)


def test_prefetch_raises_an_error_of_its_items_after_the_results_before_it():
    def items() -> Iterator[int]:
        yield from range(5)
        raise ValueError("cut")

    got = []
    with pytest.raises(ValueError, match="cut"):
        for y in prefetch(lambda x: x * 10, items(), ahead=4):
            got.append(y)
    assert got == [0, 10, 20, 30, 40]


def test_prefetch_ahead_below_one_still_maps_every_item():
    for ahead in (0, -1):
        assert list(prefetch(lambda x: x * 2, range(5), ahead=ahead)) == [0, 2, 4, 6, 8]
