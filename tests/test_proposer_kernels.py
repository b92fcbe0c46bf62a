"""The proposer's fast paths give what their straightforward versions give, bit for bit,
on the golden logs' frames and on random input: numpy's own and, where the install built
it, the compiled one (``_kernels.c``), each test run both ways."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from doraemon_replay.agent.exploration import TILE, ExplorationMap
from doraemon_replay.agent.proposer import (
    DEPTH_STRIDE,
    ActionProposer,
    PointCloud,
    _product_rows,
    ground_points,
    ray_distances,
)
from doraemon_replay.config import SimConfig
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.numeric import compiled, fixedmath
from doraemon_replay.replay.session import rebuild
from doraemon_replay.types import CameraIntrinsics, Observation, Pose

ROOT = Path(__file__).parents[1]
COMPILED = compiled.BUILT


GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap")) + sorted(
    (ROOT / "fixtures" / "golden-1.0").glob("*.mcap"))


def _plain_ground_points(obs: Observation, sim: SimConfig, tol: float) -> PointCloud:
    """Every depth pixel unprojected, then split by height, as first written."""
    depth = np.asarray(obs.depth, dtype=np.float32)[::DEPTH_STRIDE, ::DEPTH_STRIDE]
    h, w = depth.shape
    ok = np.isfinite(depth) & (depth > 0)
    if not ok.any():
        return PointCloud(np.zeros((0, 2)), np.zeros((0, 2)), 0)
    k = obs.intrinsics
    v, u = np.mgrid[0:h, 0:w]
    ru, rv = (u * DEPTH_STRIDE - k.cx) / k.fx, (v * DEPTH_STRIDE - k.cy) / k.fy
    z = depth[ok].astype(np.float64)
    rot = fixedmath.matmul(obs.t_world_camera[:3, :3], np.stack([ru[ok] * z, rv[ok] * z, z]))
    t = obs.t_world_camera[:3, 3]
    dx = (rot[0] + t[0]) - obs.pose.x
    dy = (rot[1] + t[1]) - obs.pose.y
    height = (rot[2] + t[2]) - obs.pose.z
    c, s = math.cos(obs.pose.yaw), math.sin(obs.pose.yaw)

    def local(sel: np.ndarray) -> np.ndarray:
        out = np.empty((len(sel), 2))
        out[:, 0] = c * dx[sel] + s * dy[sel]
        out[:, 1] = -s * dx[sel] + c * dy[sel]
        return out

    floor = np.flatnonzero(np.abs(height) < tol)
    obstacle = np.flatnonzero((height >= tol) & (height <= sim.agent_height + 0.1))
    return PointCloud(local(floor), local(obstacle), int(ok.sum()))


def _dense_rays(cloud: PointCloud, thetas: np.ndarray, radius: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """``ray_distances`` testing every (point, direction) pair."""
    d = np.stack([np.cos(thetas), np.sin(thetas)], axis=0)
    nearest = np.full(len(thetas), np.inf)
    if len(cloud.floor) == 0:
        return np.zeros(len(thetas)), nearest
    along = cloud.floor[:, :1] * d[0] + cloud.floor[:, 1:] * d[1]
    perp = np.abs(cloud.floor[:, :1] * d[1] - cloud.floor[:, 1:] * d[0])
    out = np.where((perp < radius) & (along > 0), along, 0.0).max(axis=0)
    if len(cloud.obstacles):
        along = cloud.obstacles[:, :1] * d[0] + cloud.obstacles[:, 1:] * d[1]
        perp = np.abs(cloud.obstacles[:, :1] * d[1] - cloud.obstacles[:, 1:] * d[0])
        nearest = np.where((perp < radius) & (along > -radius), along, np.inf).min(axis=0)
        out = np.minimum(out, nearest - radius)
    return np.maximum(out, 0.0), nearest


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("path", GOLDEN, ids=lambda p: f"{p.parent.name}/{p.stem[:24]}")
def test_golden_frames_clouds_and_kernelss_equal_the_plain_formulas(path, kernels):
    with EpisodeLog(path) as log:
        cfg = rebuild(log).config
        frames = [obs for _, obs in log.frames(segmentation=False)]
    assert frames
    thetas = ActionProposer(cfg.proposer, cfg.sim, ExplorationMap((0.0, 0.0))).thetas
    radius = cfg.sim.agent_radius
    rng = np.random.default_rng(9)
    for obs in frames:
        cloud = ground_points(obs, cfg.sim, cfg.proposer.navigable_height_tol)
        plain = _plain_ground_points(obs, cfg.sim, cfg.proposer.navigable_height_tol)
        assert _same(cloud.floor, plain.floor) and _same(cloud.obstacles, plain.obstacles)
        assert cloud.valid_pixels == plain.valid_pixels
        for k in (thetas, np.linspace(-math.pi, math.pi, 61)):  # and windows across +-pi
            free, nearest = ray_distances(cloud, k, radius)
            want_free, want_nearest = _dense_rays(cloud, k, radius)
            assert _same(free, want_free) and _same(nearest, want_nearest)
        # The entries read from a product of some rows are the whole product's.
        d = np.stack([np.cos(thetas), np.sin(thetas)], axis=0)
        for pts in (cloud.floor, cloud.obstacles):
            whole = pts[:, :1] * d[0] + pts[:, 1:] * d[1]
            for m in (1, 2, 3, 5, 8, 33, 100):
                rows = rng.choice(len(pts), size=min(m, len(pts)), replace=m > len(pts))
                cols = rng.integers(0, len(thetas), len(rows))
                assert _same(_product_rows(pts, rows, d), whole[rows])
                assert _same(_product_rows(pts, rows, d, cols), whole[rows, cols])


@pytest.mark.parametrize("seed", range(10))
def test_kernelss_of_near_and_wrapped_points_equal_the_dense_test(seed, kernels):
    # Points inside 1.5 radii (every direction tested), behind the body (windows across
    # +-pi), on the window edges, and directions on both uniform and uneven grids.
    rng = np.random.default_rng(700 + seed)
    n = int(rng.integers(1, 4000))
    rr = np.concatenate([rng.uniform(0.0, 0.4, n // 4), rng.uniform(0.1, 6.0, n - n // 4)])
    ph = rng.uniform(-math.pi, math.pi, n)
    floor = np.stack([rr * np.cos(ph), rr * np.sin(ph)], axis=1)
    m = int(rng.integers(0, 3000))
    ro, po = rng.uniform(0.05, 5.0, m), rng.uniform(-math.pi, math.pi, m)
    obstacles = np.stack([ro * np.cos(po), ro * np.sin(po)], axis=1)
    radius = float(rng.uniform(0.05, 0.4))
    step = 2 * math.pi / int(rng.integers(12, 120))
    # points exactly one radius off a direction: the perp test's own boundary
    ks = rng.integers(-10, 11, 200) * step
    dist = rng.uniform(0.3, 4.0, 200)
    side = rng.choice([-1.0, 1.0], 200) * radius
    edge = np.stack([dist * np.cos(ks) - side * np.sin(ks), dist * np.sin(ks) + side * np.cos(ks)], 1)
    cloud = PointCloud(np.concatenate([floor, edge]), np.concatenate([obstacles, edge]), 0)
    for thetas in (np.arange(-10, 11) * step, np.arange(-int(math.pi / step), int(math.pi / step) + 1) * step,
                   np.sort(rng.uniform(-2.0, 2.0, 17)), np.array([0.1, 0.3])):
        free, nearest = ray_distances(cloud, thetas, radius)
        want_free, want_nearest = _dense_rays(cloud, thetas, radius)
        assert _same(free, want_free) and _same(nearest, want_nearest)


def _plain_mark_rays(m: ExplorationMap, x: float, y: float, ends: list[tuple[float, float]]) -> None:
    """``mark_rays`` as first written: cells one by one, a masked add per tile."""
    if not ends:
        return
    reach = max(math.hypot(ex - x, ey - y) for ex, ey in ends) + m.thickness * m.res
    j0, i0 = m.cell(x - reach, y - reach)
    j1, i1 = m.cell(x + reach, y + reach)
    j0, i0, j1, i1 = max(0, j0), max(0, i0), min(m.n - 1, j1), min(m.n - 1, i1)
    if j1 <= j0 or i1 <= i0:
        return
    cells = [m.cell(px, py) for px, py in ((x, y), *ends)]
    pad = m.thickness + 2
    j0, j1 = max(j0, min(c[0] for c in cells) - pad), min(j1, max(c[0] for c in cells) + pad)
    i0, i1 = max(i0, min(c[1] for c in cells) - pad), min(i1, max(c[1] for c in cells) + pad)
    if j1 < j0 or i1 < i0:
        return
    mask = np.zeros((j1 - j0 + 1, i1 - i0 + 1), dtype=np.uint8)
    xy = np.array([(ci - i0, cj - j0) for cj, ci in cells], dtype=np.int32)
    segments = [np.array([xy[0], p], dtype=np.int32) for p in xy[1:]]
    cv2.polylines(mask, segments, False, 1, m.thickness, lineType=cv2.LINE_8)
    for tj in range(j0 // TILE, j1 // TILE + 1):
        for ti in range(i0 // TILE, i1 // TILE + 1):
            a0, a1 = max(j0, tj * TILE), min(j1 + 1, (tj + 1) * TILE)
            b0, b1 = max(i0, ti * TILE), min(i1 + 1, (ti + 1) * TILE)
            part = mask[a0 - j0:a1 - j0, b0 - i0:b1 - i0]
            tile = m.tiles.get((tj, ti))
            if tile is None:
                if not part.any():
                    continue
                tile = m.tiles[(tj, ti)] = np.zeros((TILE, TILE), dtype=np.uint8)
            window = tile[a0 - tj * TILE:a1 - tj * TILE, b0 - ti * TILE:b1 - ti * TILE]
            np.add(window, part, out=window, where=window < 255)


@pytest.mark.parametrize("seed", range(6))
def test_mark_rays_counts_equal_the_plain_loop(seed):
    rng = np.random.default_rng(40 + seed)
    fast = ExplorationMap((0.3, -0.2), size_m=12.0, thickness_m=float(rng.uniform(0.02, 0.8)))
    plain = copy.deepcopy(fast)
    x0, y0 = 0.3, -0.2
    for step in range(320):  # past 255 visits of the start cell: the counts saturate
        x0 += float(rng.normal(0, 0.002))
        y0 += float(rng.normal(0, 0.002))
        x, y = x0, y0
        if step % 50 == 49:  # now and then near the map's edge, partly off it
            x, y = float(rng.uniform(-6.5, 6.5)), float(rng.uniform(-6.5, 6.5))
        n = int(rng.integers(1, 34)) if step % 37 else 0
        r = rng.uniform(0.0, 3.0, n)
        a = rng.uniform(-math.pi, math.pi, n)
        ends = [(x + float(ri * math.cos(ai)), y + float(ri * math.sin(ai)))
                for ri, ai in zip(r, a, strict=True)]
        fast.mark_rays(x, y, ends)
        _plain_mark_rays(plain, x, y, ends)
    assert sorted(fast.tiles) == sorted(plain.tiles)
    for key, tile in fast.tiles.items():
        assert _same(tile, plain.tiles[key])
    assert fast.counts.max() == 255


@pytest.mark.skipif(not COMPILED, reason="_kernels.c was not built here")
def test_the_compiled_passes_refuse_buffers_of_the_wrong_size():
    kern = compiled.kernels()
    assert kern is not None
    pts, d = np.zeros((4, 2)), np.ones(5)
    with pytest.raises(ValueError, match="corridor_extremes"):
        kern.corridor_extremes(pts, pts, d, np.ones(4), -1.0, 0.1, 0.17)  # directions differ
    with pytest.raises(ValueError, match="corridor_extremes"):
        kern.corridor_extremes(np.zeros(3), pts, d, d, -1.0, 0.1, 0.17)  # half a point
    with pytest.raises(ValueError, match="corridor_extremes"):
        kern.corridor_extremes(pts, pts, d, d, -1.0, 0.0, 0.17)  # no grid step
    rot, rays = np.eye(3), np.zeros(4)
    args = (0, 0, 0, 0, 0, 0, 1, 0, 0.05, 1.0)
    with pytest.raises(ValueError, match="ground_cloud"):  # 8 x 9 is not the depth's shape
        kern.ground_cloud(np.zeros((8, 8), np.float32), 8, 9, 4, rays, rays, rot, *args,
                          np.empty(8))
    with pytest.raises(ValueError, match="ground_cloud"):  # no room for the points
        kern.ground_cloud(np.zeros((8, 8), np.float32), 8, 8, 4, rays, rays, rot, *args,
                          np.empty(7))
    with pytest.raises(ValueError, match="ground_cloud"):  # not a 3 x 3 rotation
        kern.ground_cloud(np.zeros((8, 8), np.float32), 8, 8, 4, rays, rays, np.eye(4), *args,
                          np.empty(8))
    with pytest.raises(TypeError):
        kern.ground_cloud(np.zeros((8, 8), np.float32), 8, 8, 4, rays, rays, rot, *args,
                          b"read-only")


def test_odd_depth_images_give_the_plain_clouds(kernels):
    # Non-finite and negative depth, a float64 image, a strided view, sizes off the grid:
    # the compiled pass takes what it can, numpy the rest; the points are the plain ones.
    rng = np.random.default_rng(5)
    sim = SimConfig()
    for shape in ((37, 50), (36, 48), (1, 1), (3, 640)):
        depth = rng.uniform(0.0, 6.0, shape).astype(np.float32)
        depth.flat[rng.integers(0, depth.size, depth.size // 7)] = np.nan
        depth.flat[rng.integers(0, depth.size, depth.size // 9)] = np.inf
        depth.flat[rng.integers(0, depth.size, depth.size // 9)] = -1.0
        for img in (depth, depth.astype(np.float64), np.asfortranarray(depth),
                    np.zeros(shape, np.float32)):
            pose_yaw = float(rng.uniform(-3, 3))
            k = CameraIntrinsics(fx=300.0, fy=300.0, cx=shape[1] / 2, cy=shape[0] / 2,
                                 width=shape[1], height=shape[0])
            t = np.eye(4)
            t[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # camera looking along +x
            t[:3, 3] = [0.2, -0.1, sim.camera_height]
            obs = Observation(rgb=np.zeros((*shape, 3), np.uint8), depth=img,
                              pose=Pose(0.2, -0.1, 0.0, pose_yaw), intrinsics=k,
                              t_world_camera=t, step=0, t_ns=0)
            cloud = ground_points(obs, sim, 0.05)
            plain = _plain_ground_points(obs, sim, 0.05)
            assert _same(cloud.floor, plain.floor) and _same(cloud.obstacles, plain.obstacles)
            assert cloud.valid_pixels == plain.valid_pixels


# Inputs a hostile review found where one path was wrong, raised or crashed: each now gives
# the dense test's answer both ways (a one-point cloud's dense product is a gemv, one ulp
# off the gemm for some values, so those cases use two points).
_EDGE = {
    "no pairs at all": ([[3.0, 1.0], [3.0, 1.0]], [], np.linspace(-1, 1, 5), 0.2),
    "bearing +pi from y = -0.0": ([[-4.6, -0.0], [-4.6, -0.0]], [], np.linspace(-np.pi, np.pi, 9), 0.2),
    "obstacle at -0.0": ([], [[-4.6, -0.0], [-4.6, -0.0]], np.linspace(-np.pi, np.pi, 9), 0.2),
    "float32 directions": ([[3.0, 0.0], [3.0, 0.0]], [[2.0, 0.0], [2.0, 0.0]],
                           np.array([0.0, 1.0], np.float32), 0.2),
    "bins finer than the margin": ([[2.6595378768949214, 2.5292926914331275]] * 2, [],
                                   0.7483752581383385 + np.arange(50) * 0.000275014, 0.001),
    "a step of 1e-7": ([[3.0, 0.0], [3.0, 0.0]], [], np.array([0.0, 1e-7]), 0.2),
    "a step of 10 rad": ([[3.0, 0.0], [3.0, 0.0]], [], np.array([0.0, 10.0]), 0.2),
    "radius 0": ([[3.0, 0.0], [3.0, 0.0]], [], np.linspace(-1, 1, 5), 0.0),
    "radius inf": ([[3.0, 0.0], [3.0, 0.5]], [[2.0, 0.0], [2.0, 1.0]], np.linspace(-1, 1, 5), np.inf),
    "a cloud at 1e-150": ([[1e-150, 0.0], [1e-150, 0.0]], [], np.linspace(-0.6, 0.6, 5), 6e-151),
    "a NaN point": ([[-1.7435844034610524, 0.16079396403105406], [-2.927011974949786, np.nan]],
                    [], np.linspace(-np.pi, np.pi / 3, 3), 0.18),
    "an infinite point": ([[1.5774896462993642, 0.0], [np.inf, 0.0]], [],
                          np.linspace(-0.2731819698773733, 0.2731819698773733, 3), 0.18),
    "a fan past 3 pi": ([[3.0, 0.0], [-3.0, 0.1]], [[0.0, 4.0], [1.0, 4.0]],
                        np.linspace(-4 * np.pi, 4 * np.pi, 97), 0.3),
    "points at 1e300": ([[1e300, 1e300], [3.0, 0.0]], [[1e300, -1e300], [2.0, 0.1]],
                        np.linspace(-1, 1, 9), 0.2),
}


@pytest.mark.parametrize("case", sorted(_EDGE))
def test_edge_clouds_give_the_dense_answer(case, kernels):
    floor, obstacles, thetas, radius = _EDGE[case]
    cloud = PointCloud(np.array(floor, dtype=float).reshape(-1, 2),
                       np.array(obstacles, dtype=float).reshape(-1, 2), 0)
    with np.errstate(all="ignore"):
        free, nearest = ray_distances(cloud, thetas, radius)
        want_free, want_nearest = _dense_rays(cloud, thetas, radius)
    assert _same(free, want_free) and _same(nearest, want_nearest)


def test_integer_clouds_are_refused_both_ways(kernels):
    cloud = PointCloud(np.array([[3, 0], [4, 1]]), np.array([[2, 2]]), 3)
    with pytest.raises(TypeError):
        ray_distances(cloud, np.linspace(-1, 1, 5), 0.2)


@pytest.mark.skipif(not COMPILED, reason="_kernels.c was not built here")
def test_the_raw_kernels_refuse_what_they_cannot_take():
    kern = compiled.kernels()
    assert kern is not None
    th = np.linspace(-1, 1, 5)
    d0, d1 = np.cos(th), np.sin(th)
    pt, none = np.array([[3.0, 0.0]]), np.zeros((0, 2))
    near, best = kern.corridor_extremes(none, none, d0, d1, -1.0, 0.5, 0.2)
    assert near == b"" and np.frombuffer(best).tolist() == [0.0] * 5 + [-np.inf] * 5
    for first, step, radius in ((-1e300, 0.5, 0.2), (-1.0, 1e-9, 0.2), (-1.0, 0.5, np.nan),
                                (np.inf, 0.5, 0.2), (-1.0, 0.5, 0.0)):
        with pytest.raises(ValueError, match="corridor_extremes"):
            kern.corridor_extremes(pt, none, d0, d1, first, step, radius)
    odd = memoryview(bytearray(17))[1:]  # 16 bytes, one off alignment
    with pytest.raises(ValueError, match="corridor_extremes"):
        kern.corridor_extremes(odd, none, d0, d1, -1.0, 0.5, 0.2)
    rest = (np.eye(3), 0, 0, 0, 0, 0, 0, 1, 0, 0.05, 1.0, np.empty(2))
    with pytest.raises(ValueError, match="ground_cloud"):
        kern.ground_cloud(np.ones(1, np.float32), 2**62 + 1, 1, 1, np.ones(1), np.ones(1), *rest)
    with pytest.raises(ValueError, match="ground_cloud"):
        kern.ground_cloud(np.ones((4, 4), np.float32), 4, 4, 2**62, np.ones(1), np.ones(1),
                          *rest)
    table = np.arange(65536) / 1e3
    with pytest.raises(ValueError, match="mm_points"):
        kern.mm_points(np.ones(2, np.uint16), 2**62 + 1, 2, 1, np.ones(2), np.ones(2), table,
                       np.ones(65536, np.uint8), np.empty(6))


@pytest.mark.skipif(not COMPILED, reason="_kernels.c was not built here")
def test_a_finalizer_calling_the_search_while_it_returns_changes_nothing():
    # The result tuple's allocation may run the garbage collector, and a finalizer there may
    # search again: the first call's answer is copied out of the shared buffers before.
    import gc

    kern = compiled.kernels()
    assert kern is not None
    th = np.linspace(-np.pi, np.pi, 361)
    d0, d1, step = np.cos(th), np.sin(th), 2 * np.pi / 360
    small, none = np.array([[3.0, 0.0], [4.0, 0.0]]), np.zeros((0, 2))
    big = np.random.default_rng(0).uniform(-20, 20, (20000, 2))
    ran = []

    class Bomb:
        def __del__(self):
            ran.append(1)
            kern.corridor_extremes(big, none, d0, d1, -np.pi, step, 0.2)

    expected = kern.corridor_extremes(small, none, d0, d1, -np.pi, step, 0.2)
    kern.corridor_extremes(big, none, d0, d1, -np.pi, step, 0.2)
    old = gc.get_threshold()
    gc.collect()
    try:
        hold = [(i, i) for i in range(5000)]  # no 2-tuple left on the free list
        b = Bomb()
        b.self = b
        del b
        gc.set_threshold(1)
        got = kern.corridor_extremes(small, none, d0, d1, -np.pi, step, 0.2)
    finally:
        gc.set_threshold(*old)
    del hold
    gc.collect()
    assert got == expected
    assert ran  # the finalizer did run (during the call or at the collection after it)
