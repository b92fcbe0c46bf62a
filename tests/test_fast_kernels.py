"""The hot-path kernels give exactly what the straightforward versions give (bit for bit)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from doraemon_replay.agent.proposer import PointCloud, free_distances, ray_distances
from doraemon_replay.numeric import compiled
from doraemon_replay.numeric.metrics import AoriPaper, aori, visible_cells, visible_keys
from doraemon_replay.numeric.quantize import mm_to_depth
from doraemon_replay.vlm.keys import FrameHashes, image_hash


def _dense_free_distances(cloud: PointCloud, thetas: np.ndarray, radius: float) -> np.ndarray:
    d = np.stack([np.cos(thetas), np.sin(thetas)], axis=0)
    if len(cloud.floor) == 0:
        return np.zeros(len(thetas))
    along_f = cloud.floor[:, :1] * d[0] + cloud.floor[:, 1:] * d[1]
    perp_f = np.abs(cloud.floor[:, :1] * d[1] - cloud.floor[:, 1:] * d[0])
    out = np.where((perp_f < radius) & (along_f > 0), along_f, 0.0).max(axis=0)
    if len(cloud.obstacles):
        along_o = cloud.obstacles[:, :1] * d[0] + cloud.obstacles[:, 1:] * d[1]
        perp_o = np.abs(cloud.obstacles[:, :1] * d[1] - cloud.obstacles[:, 1:] * d[0])
        hit = (perp_o < radius) & (along_o > -radius)
        out = np.minimum(out, np.where(hit, along_o, np.inf).min(axis=0) - radius)
    return np.maximum(out, 0.0)


@pytest.mark.parametrize("seed", range(40))
def test_free_distances_equal_the_dense_test(seed):
    rng = np.random.default_rng(seed)
    scale = rng.uniform(0.05, 5.0)
    floor = rng.normal(scale=scale, size=(int(rng.integers(0, 3000)), 2))
    obstacles = rng.normal(scale=scale, size=(int(rng.integers(0, 800)), 2))
    if seed % 3 == 0:  # everything behind the body, bearings near +-pi
        floor[:, 0] = -np.abs(floor[:, 0])
    cloud = PointCloud(floor, obstacles, len(floor) + len(obstacles))
    for thetas in (np.arange(-16, 17) * 2 * math.pi / 60, np.linspace(-math.pi, math.pi, 61),
                   np.array([0.4]), np.array([0.3, -0.2, 0.1])):  # the last one unsorted
        got = free_distances(cloud, thetas, 0.17)
        np.testing.assert_array_equal(got, _dense_free_distances(cloud, thetas, 0.17))


@pytest.mark.parametrize("seed", range(12))
def test_corridors_of_large_clouds_equal_the_dense_test(seed):
    # Thousands of points (as a 640x360 frame gives): the pruned corridor test's bearing
    # windows, their tested ends and the close pairs read from the product of their rows.
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(300, 6000))
    rr = rng.uniform(0.1, 5.0, n) ** rng.uniform(0.5, 2.0)
    ph = rng.uniform(-1.2, 1.2, n)
    floor = np.stack([rr * np.cos(ph), rr * np.sin(ph)], axis=1)
    wall_y = rng.uniform(-3.0, 3.0, n)
    wall_x = rng.uniform(0.3, 4.0) + 0.4 * np.sin(wall_y * rng.uniform(0.0, 3.0)) \
        + rng.normal(0.0, 0.05, n)
    obstacles = np.concatenate([np.stack([wall_x, wall_y], axis=1),
                                rng.normal(scale=1.5, size=(n // 10, 2))])
    cloud = PointCloud(floor, obstacles, len(floor) + len(obstacles))
    thetas = np.arange(-16, 17) * 2 * math.pi / 60
    got, nearest = ray_distances(cloud, thetas, 0.17)
    np.testing.assert_array_equal(got, _dense_free_distances(cloud, thetas, 0.17))
    d = np.stack([np.cos(thetas), np.sin(thetas)], axis=0)
    along = obstacles[:, :1] * d[0] + obstacles[:, 1:] * d[1]
    perp = np.abs(obstacles[:, :1] * d[1] - obstacles[:, 1:] * d[0])
    dense = np.where((perp < 0.17) & (along > -0.17), along, np.inf).min(axis=0)
    assert nearest.tobytes() == dense.tobytes()


class _LoopAori:
    """The paper AORI as first written: a loop over every earlier step."""

    def __init__(self, threshold: int) -> None:
        self.threshold, self.steps, self.counts, self.r = threshold, [], {}, 0.0

    def update(self, cells: np.ndarray) -> float:
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        keys = np.unique((cells[:, 0] << 32) ^ (cells[:, 1] & 0xFFFFFFFF))
        t = len(self.steps) + 1
        if self.steps:
            hits = sum(1 for prev in self.steps
                       if np.count_nonzero(np.isin(prev, keys, assume_unique=True))
                       >= self.threshold)
            self.r = hits / (t - 1)
        self.steps.append(keys)
        for key in keys.tolist():
            self.counts[key] = self.counts.get(key, 0) + 1
        lam = 0.8 * (len(self.counts) * 0.1 * 0.1) / 2500.0 * t
        n_obs = sum(1 for c in self.counts.values() if c >= self.threshold)
        return aori(self.r, min(1.0, n_obs / lam) if lam > 0 else 0.0)


@pytest.mark.parametrize("seed", range(6))
def test_paper_aori_equals_the_loop_over_earlier_steps(seed, kernels):
    rng = np.random.default_rng(seed)
    threshold = int(rng.integers(1, 5))
    fast, slow = AoriPaper(explore_threshold=threshold), _LoopAori(threshold)
    x = y = 0
    for t in range(140):  # more than 64 steps: the bit sets span several words
        x += int(rng.integers(-3, 4))
        y += int(rng.integers(-3, 4))
        cells = np.stack([rng.integers(x - 9, x + 9, 150), rng.integers(y - 9, y + 9, 150)], 1)
        if t % 23 == 5:
            cells = cells[:0]  # a step that sees nothing
        assert fast.update(cells) == slow.update(cells)


def test_visible_keys_from_millimetres_equal_the_cells_from_metres():
    rng = np.random.default_rng(3)
    mm = rng.integers(0, 7000, size=(90, 160)).astype(np.uint16)
    k = np.array([[40.0, 0, 79.5], [0, 40.0, 44.5], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # looking along +x, level
    pose[:3, 3] = [1.0, -2.0, 1.5]
    cells = visible_cells(mm_to_depth(mm), k, pose, grid=0.1)
    keys = visible_keys(mm, k, pose, grid=0.1)
    assert len(cells) == len(keys) > 0 and cells.min() < 0  # negative cells round-trip
    np.testing.assert_array_equal(keys, np.unique((cells[:, 0] << 32) + (cells[:, 1] & 0xFFFFFFFF)))
    np.testing.assert_array_equal(visible_keys(mm_to_depth(mm), k, pose, grid=0.1), keys)


def test_the_millimetre_tables_hold_every_uint16_value_as_the_metres_path_sees_it():
    from doraemon_replay.numeric.metrics import _mm_tables

    every = np.arange(65536, dtype=np.uint16)
    z = mm_to_depth(every).astype(np.float32).astype(np.float64)  # the float path's values
    for max_depth in (5.0, 2.5, 65.535, 100.0):
        metres, usable = _mm_tables(max_depth)
        np.testing.assert_array_equal(metres, z)
        np.testing.assert_array_equal(usable, np.isfinite(z) & (z > 0) & (z <= max_depth))
    # a whole image through both paths, depths beyond max_depth and zeros included
    rng = np.random.default_rng(4)
    mm = rng.integers(0, 65536, size=(90, 160)).astype(np.uint16)
    k = np.array([[40.0, 0, 79.5], [0, 40.0, 44.5], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    for max_depth in (5.0, 70.0):
        np.testing.assert_array_equal(visible_keys(mm, k, pose, grid=0.1, max_depth=max_depth),
                                      visible_keys(mm_to_depth(mm), k, pose, grid=0.1,
                                                   max_depth=max_depth))


def test_each_frame_image_is_hashed_once_per_step_and_again_in_a_later_step():
    hashes = FrameHashes()
    buf = np.zeros((4, 5, 3), dtype=np.uint8)
    first = hashes.get(buf, 0)
    buf[0, 0, 0] = 7  # a robot loop refilling its buffer for the next frame
    assert hashes.get(buf, 0) == first  # within a step: hashed once
    assert hashes.get(buf, 1) == image_hash(buf) != first  # a later step: hashed again
    assert hashes.get(buf, None) == image_hash(buf)
    for i in range(20):  # bounded: old frames fall out
        hashes.get(np.full((2, 2), i, dtype=np.uint8), 2)
    assert len(hashes._entries) <= hashes.size


@pytest.mark.parametrize("seed", range(8))
def test_a_drawn_copy_of_a_frame_hashes_as_itself(seed):
    rng = np.random.default_rng(seed)
    shape = [(360, 640, 3), (37, 21, 3), (17, 16), (1, 9, 3)][seed % 4]
    frame = rng.integers(0, 256, size=shape, dtype=np.uint8)
    hashes = FrameHashes()
    assert hashes.get(frame, 3) == image_hash(frame)
    drawn = frame.copy()
    if seed % 3:  # some rows drawn on (none at all for the others)
        rows = rng.integers(0, shape[0], size=int(rng.integers(1, 4)))
        drawn[rows] = 255 - drawn[rows]
    hashes.derived(drawn, frame)
    assert hashes.get(drawn, 3) == image_hash(drawn)
    other = frame.copy()  # a later step: the frame's saved states are not used
    other[-1] ^= 1
    hashes.derived(other, frame)
    assert hashes.get(other, 4) == image_hash(other)


@pytest.mark.parametrize("seed", range(8))
def test_visible_keys_compiled_and_numpy_agree(seed, monkeypatch):
    # Dense and sparse cell boxes, cells on both sides of zero, cells beyond 32 bits (numpy
    # decides those), all-invalid images, strided views and odd sizes: both ways, one answer.
    if not compiled.BUILT:
        pytest.skip("_kernels.c was not built here (no C compiler at install)")
    rng = np.random.default_rng(90 + seed)
    h, w = int(rng.integers(1, 120)), int(rng.integers(1, 200))
    mm = rng.integers(0, 9000, size=(h, w)).astype(np.uint16)
    if seed == 3:
        mm[:] = 0
    k = np.array([[40.0, 0, w / 2], [0, 40.0, h / 2], [0, 0, 1]])
    pose = np.eye(4)
    yaw = float(rng.uniform(-math.pi, math.pi))
    level = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    turn = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0],
                     [0, 0, 1]])
    pose[:3, :3] = turn @ level
    pose[:3, 3] = rng.uniform(-5, 5, 3) * (1e9 if seed == 5 else 1.0)
    grid = (0.1, 0.003, 1e-10, 0.25)[seed % 4]
    stride = int(rng.integers(1, 6))
    for image in (mm, mm[::2, 1:], np.asfortranarray(mm)):
        got = {}
        for on in (True, False):
            monkeypatch.setattr(compiled, "ENABLED", on)
            got[on] = visible_keys(image, k, pose, grid=grid, stride=stride)
        assert got[True].dtype == got[False].dtype == np.int64
        np.testing.assert_array_equal(got[True], got[False])


def test_the_first_changed_row_both_ways(kernels):
    from doraemon_replay.vlm.keys import _first_changed_row

    rng = np.random.default_rng(12)
    for shape, dtype in (((360, 640, 3), np.uint8), ((37, 21, 3), np.uint8), ((9, 7), np.uint16),
                         ((1, 1), np.uint8), ((64, 64), np.uint8)):
        a = rng.integers(0, 200, size=shape).astype(dtype)
        assert _first_changed_row(a, a.copy()) is None
        flat = a.reshape(-1).view(np.uint8)
        for at in sorted({0, 1, 4095, 4096, 4097, flat.size // 2, flat.size - 1}):
            if at >= flat.size:
                continue
            b = a.copy()
            b.reshape(-1).view(np.uint8)[at] ^= 0x5A
            assert _first_changed_row(a, b) == at // (a.nbytes // shape[0])


def test_visible_keys_of_a_box_past_2_63_cells_both_ways(monkeypatch):
    mm = np.array([[1000, 1000]], np.uint16)
    k = np.array([[2.5e-10, 0, 0.5], [0, 1, 0], [0, 0, 1]])
    pose = np.eye(4)
    pose[1, :3] = [1, 0, 0]
    got = {}
    for on in (True, False):
        monkeypatch.setattr(compiled, "ENABLED", on)
        got[on] = visible_keys(mm, k, pose, grid=1.0, stride=1)
    np.testing.assert_array_equal(got[True], got[False])
    assert len(got[True]) == 2
    with pytest.raises(TypeError):
        visible_keys(mm, k, pose, grid=1.0, stride=2.5)


def test_the_clean_depth_maximum_both_ways(kernels):
    from doraemon_replay.agent.core import _clean_depth_max

    rng = np.random.default_rng(8)
    for shape in ((360, 640), (1, 1), (7, 13)):
        clean = rng.uniform(0, 9, shape).astype(np.float32)
        assert _clean_depth_max(clean) == float(clean.max())
        assert _clean_depth_max(np.zeros(shape, np.float32)) == 0.0
        tiny = np.full(shape, np.float32(1e-44))  # subnormal
        assert _clean_depth_max(tiny) == float(tiny.max())
        for bad in (-0.0, -1.0, np.nan, np.inf, -np.inf):
            img = clean.copy()
            img.flat[int(rng.integers(0, img.size))] = bad
            assert _clean_depth_max(img) is None
        assert _clean_depth_max(clean[:, ::2]) == float(clean[:, ::2].max())  # a strided view
    assert _clean_depth_max(np.zeros((0, 3), np.float32)) is None
    assert _clean_depth_max(np.zeros((2, 2))) is None  # float64: the caller's general path


@pytest.mark.skipif(not compiled.BUILT, reason="_kernels.c was not built here")
def test_paper_aori_state_is_the_same_both_ways(monkeypatch):
    rng = np.random.default_rng(31)
    a, b = AoriPaper(explore_threshold=2), AoriPaper(explore_threshold=2)
    for t in range(300):  # past 255 steps and several regrowths of the bit sets
        cells = rng.integers(-40 + t // 3, 40 + t // 3, size=(int(rng.integers(0, 900)), 2))
        monkeypatch.setattr(compiled, "ENABLED", True)
        ra = a.update(cells)
        monkeypatch.setattr(compiled, "ENABLED", False)
        rb = b.update(cells)
        assert ra == rb and a.r_overlap == b.r_overlap and a.d_norm == b.d_norm
    np.testing.assert_array_equal(a._known, b._known)
    np.testing.assert_array_equal(a._slot, b._slot)
    n = a._n_cells
    np.testing.assert_array_equal(a._counts[:n], b._counts[:n])
    np.testing.assert_array_equal(a._bits[:n, :38], b._bits[:n, :38])


@pytest.mark.skipif(not compiled.BUILT, reason="_kernels.c was not built here")
def test_the_aori_kernel_refuses_bad_state():
    kern = compiled.kernels()
    assert kern is not None
    z, bits, counts = np.zeros(0, np.int64), np.zeros((4, 2), np.uint8), np.zeros(4, np.int64)
    out = np.empty(8, np.int64)
    with pytest.raises(ValueError, match="ascend"):
        kern.aori_step(z, z, bits, 2, counts, np.array([3, 1], np.int64), 1, 2, out, out.copy())
    with pytest.raises(ValueError, match="too short"):
        kern.aori_step(z, z, bits, 2, counts, np.arange(5, dtype=np.int64), 1, 2, out, out.copy())
    with pytest.raises(ValueError, match="aori_step"):
        kern.aori_step(z, z, bits, 2, counts, np.arange(2, dtype=np.int64), 17, 2, out, out.copy())
    with pytest.raises(ValueError, match="aori_step"):  # a width past 2**60: no overflow
        kern.aori_step(z, z, np.zeros(0, np.uint8), (1 << 61) + 1, z, z, 8, 1, z, z)
    known, slot = np.array([5], np.int64), np.array([9], np.int64)
    with pytest.raises(ValueError, match="slot outside"):
        kern.aori_step(known, slot, bits, 2, counts, np.array([5], np.int64), 2, 2, out, out.copy())
