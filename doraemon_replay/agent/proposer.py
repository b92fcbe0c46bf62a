"""The action proposer (after VLMnav): depth -> navigability -> rays -> arrows.

Every valid depth pixel (subsampled by a fixed stride) is unprojected into
the world; its height above the floor makes it floor (navigable) or an
obstacle (inside the body's height band). For each candidate direction the
free distance is the smaller of the nearest obstacle point in a corridor as
wide as the body (less the body's radius) and the farthest floor seen in it.
Arrows are ``min(clip_frac * r_free, max_action_dist)`` long; short ones are
dropped, explored ones rank after unexplored ones, kept arrows are spaced
apart, and the turn-around (action 0) follows its cooldown. All of it is
vectorised numpy; outputs are sorted and rounded, so equal inputs give equal
candidates.

Where the install built the kernels (:mod:`doraemon_replay.numeric.compiled`), the
unprojection with its rotation and height split, and the corridor search run
there, each in one pass: the same IEEE operations in the same order (built
without FMA contraction), so the same points and distances bit for bit, which
tests/test_proposer_kernels.py checks on every golden frame and on random
clouds, both ways. ``DORAEMON_COMPILED=0`` runs numpy's path anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from doraemon_replay.agent.exploration import ExplorationMap
from doraemon_replay.config import ProposerConfig, SimConfig
from doraemon_replay.numeric import compiled, fixedmath
from doraemon_replay.types import CameraIntrinsics, Observation

DEPTH_STRIDE = 4
DEFAULT_TURN = math.radians(60)
BLOCKED_CONE = math.radians(35)


@dataclass(frozen=True)
class Candidate:
    """One numbered arrow. ``theta`` is counter-clockwise from the heading; id 0 turns around."""

    id: int
    r: float
    theta: float
    r_free: float
    endpoint_xy: tuple[float, float]
    endpoint_px: tuple[float, float] | None
    explored: bool
    kind: str = "arrow"  # "arrow" | "turn_around" | "rotate" (a default when nothing is viable)

    def to_dict(self) -> dict[str, object]:
        return {"id": self.id, "r": self.r, "theta": self.theta, "r_free": self.r_free,
                "endpoint_xy": list(self.endpoint_xy),
                "endpoint_px": list(self.endpoint_px) if self.endpoint_px else None,
                "explored": self.explored, "kind": self.kind}

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> Candidate:
        px = d.get("endpoint_px")
        return cls(int(d["id"]), float(d["r"]), float(d["theta"]), float(d["r_free"]),  # type: ignore[arg-type, call-overload]
                   tuple(d["endpoint_xy"]), tuple(px) if px else None,  # type: ignore[arg-type]
                   bool(d["explored"]), str(d.get("kind", "arrow")))


@dataclass(frozen=True)
class PointCloud:
    """Ground-plane points of one frame in the agent frame (x forward, y left)."""

    floor: np.ndarray  # (N, 2)
    obstacles: np.ndarray  # (M, 2)
    valid_pixels: int


_RAYS: dict[tuple[int, int, float, float, float, float], np.ndarray] = {}


def _pixel_rays(h: int, w: int, k: CameraIntrinsics) -> np.ndarray:
    """``(u * stride - cx) / fx`` and ``(v * stride - cy) / fy`` of the subsampled pixels
    as two rows of ``h * w``, made once per image size and camera (the same values the
    per-frame formula gives)."""
    key = (h, w, k.fx, k.fy, k.cx, k.cy)
    hit = _RAYS.get(key)
    if hit is None:
        v, u = np.mgrid[0:h, 0:w]
        hit = np.stack([((u * DEPTH_STRIDE - k.cx) / k.fx).ravel(),
                        ((v * DEPTH_STRIDE - k.cy) / k.fy).ravel()])
        hit.flags.writeable = False
        if len(_RAYS) > 8:
            _RAYS.clear()
        _RAYS[key] = hit
    return hit


def ground_points(obs: Observation, sim: SimConfig, tol: float) -> PointCloud:
    """Unproject the depth image; split points into floor and obstacles by height."""
    full = np.asarray(obs.depth, dtype=np.float32)
    kern = compiled.kernels()
    if kern is not None and full.ndim == 2 and full.flags.c_contiguous and full.flags.aligned \
            and obs.t_world_camera.dtype == np.float64 and max(full.shape) <= 1 << 24:
        return _compiled_ground_points(kern, full, obs, sim, tol)
    depth = full[::DEPTH_STRIDE, ::DEPTH_STRIDE]
    h, w = depth.shape
    flat = depth.ravel()  # one strided copy; every later pass is contiguous
    ok = flat > 0
    ok &= flat < np.inf  # finite and positive
    valid = np.flatnonzero(ok)
    n_valid = len(valid)
    if n_valid == 0:
        empty = np.zeros((0, 2))
        return PointCloud(empty, empty, 0)
    cam = np.empty((3, n_valid))  # [u * z; v * z; z], as np.stack of the three made it
    cam[2] = flat.take(valid)
    rays = _pixel_rays(h, w, obs.intrinsics)
    for row in (0, 1):
        rays[row].take(valid, out=cam[row])
        cam[row] *= cam[2]
    # The rotation as R @ [x; y; z] (rows of x, y, z) in a fixed order of operations (no
    # BLAS: its kernel, and so the last bits, depend on the CPU), each world axis a row.
    rot = fixedmath.matmul(obs.t_world_camera[:3, :3], cam)
    t = obs.t_world_camera[:3, 3]
    height = rot[2] + t[2]
    height -= obs.pose.z
    floor = np.abs(height) < tol
    obstacle = height >= tol
    obstacle &= height <= sim.agent_height + 0.1
    # Floor rows first, then obstacle rows, each in pixel order: one pass for both.
    floor_at = np.flatnonzero(floor)
    keep = np.concatenate((floor_at, np.flatnonzero(obstacle)))
    n_floor = len(floor_at)
    dx = rot[0].take(keep)
    dx += t[0]
    dx -= obs.pose.x
    dy = rot[1].take(keep)
    dy += t[1]
    dy -= obs.pose.y
    local = _local(dx, dy, math.cos(obs.pose.yaw), math.sin(obs.pose.yaw))
    return PointCloud(local[:n_floor], local[n_floor:], n_valid)


def _compiled_ground_points(kern: ModuleType, full: np.ndarray, obs: Observation,
                            sim: SimConfig, tol: float) -> PointCloud:
    """:func:`ground_points` in one compiled pass over the grid (the unprojection, the
    same fixed-order rotation and the height split): the same points, bit for bit."""
    h, w = -(-full.shape[0] // DEPTH_STRIDE), -(-full.shape[1] // DEPTH_STRIDE)
    rays = _pixel_rays(h, w, obs.intrinsics)
    t = obs.t_world_camera[:3, 3]
    local = np.empty((h * w, 2))
    n_valid, n_floor, n_kept = kern.ground_cloud(
        full, full.shape[0], full.shape[1], DEPTH_STRIDE, rays[0], rays[1],
        np.ascontiguousarray(obs.t_world_camera[:3, :3]), float(t[0]), float(t[1]),
        float(t[2]), obs.pose.x, obs.pose.y, obs.pose.z, math.cos(obs.pose.yaw),
        math.sin(obs.pose.yaw), tol, sim.agent_height + 0.1, local)
    if n_valid == 0:
        empty = np.zeros((0, 2))
        return PointCloud(empty, empty, 0)
    return PointCloud(local[:n_floor], local[n_floor:n_kept], n_valid)


def _local(dx: np.ndarray, dy: np.ndarray, c: float, s: float) -> np.ndarray:
    """World offsets in the agent frame (x forward, y left), one row per point:
    ``c * dx + s * dy`` and ``-s * dx + c * dy``, in two reused buffers."""
    out = np.empty((len(dx), 2))
    a, b = np.multiply(dx, c), np.multiply(dy, s)
    np.add(a, b, out=out[:, 0])
    np.multiply(dx, -s, out=a)
    np.multiply(dy, c, out=b)
    np.add(a, b, out=out[:, 1])
    return out


def free_distances(cloud: PointCloud, thetas: np.ndarray, radius: float) -> np.ndarray:
    """Free distance along each direction: min(nearest obstacle - radius, farthest floor)."""
    return ray_distances(cloud, thetas, radius)[0]


def ray_distances(cloud: PointCloud, thetas: np.ndarray, radius: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(free distance, distance to the nearest obstacle)`` along each direction, in a
    corridor as wide as the body; the obstacle distance is ``inf`` where none was seen."""
    k_all = len(thetas)
    if len(cloud.floor) == 0:
        return np.zeros(k_all), np.full(k_all, np.inf)
    d, grid = _directions(thetas)
    if grid is None:
        floor_reach = _dense_extreme(cloud.floor, d, radius, floor=True)
        nearest = (_dense_extreme(cloud.obstacles, d, radius, floor=False)
                   if len(cloud.obstacles) else np.full(k_all, np.inf))
    else:
        floor_reach, nearest = _pruned_extremes(cloud.floor, cloud.obstacles, d, grid, radius)
    out = np.minimum(floor_reach, nearest - radius) if len(cloud.obstacles) else floor_reach
    return np.maximum(out, 0.0), nearest


def _dense_extreme(pts: np.ndarray, d: np.ndarray, radius: float, *, floor: bool,
                   along: np.ndarray | None = None) -> np.ndarray:
    """Per direction: the farthest floor point (0 if none) or the nearest obstacle point
    (inf if none) inside the body-wide corridor, testing every (point, direction) pair
    (``along``: the rows of :func:`_along` when the caller has them)."""
    if along is None:
        along = _along(pts, d)  # (N, K)
    perp = np.abs(pts[:, :1] * d[1] - pts[:, 1:] * d[0])
    if floor:
        return np.where((perp < radius) & (along > 0), along, 0.0).max(axis=0)
    return np.where((perp < radius) & (along > -radius), along, np.inf).min(axis=0)


WINDOW_MARGIN = 1e-3  # rad: far above the float32 window arithmetic's error (~1e-6 rad)
MAX_DIRECTIONS = 1 << 20  # a finer fan than this is searched densely
# Bins wider than this leave a window's inner directions inside the corridor by more than
# any rounding, so only a window's two ends take the perp test; finer ones test every pair.
FINE_STEP = 4 * WINDOW_MARGIN
CLOSE = 1e-12  # relative: far above an along's rounding (~1e-15)


def _along(pts: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``pts @ d`` (N, K) as ``x * cos + y * sin``: two products, each rounded, then their
    sum (no BLAS, whose FMA or not depends on the CPU; the compiled search's order too)."""
    return pts[:, :1] * d[0] + pts[:, 1:2] * d[1]


def _product_rows(pts: np.ndarray, rows: np.ndarray, d: np.ndarray,
                  cols: np.ndarray | None = None) -> np.ndarray:
    """Rows ``rows`` of :func:`_along` (or, with ``cols``, entry ``cols[j]`` of row
    ``rows[j]``): the same two products and sum, for just those entries."""
    x, y = pts[rows, 0], pts[rows, 1]
    if cols is None:
        return x[:, None] * d[0] + y[:, None] * d[1]
    return x * d[0].take(cols) + y * d[1].take(cols)


_DIRECTIONS: dict[tuple[str, bytes], tuple[np.ndarray, tuple[float, float] | None]] = {}


def _directions(thetas: np.ndarray) -> tuple[np.ndarray, tuple[float, float] | None]:
    """``[cos; sin]`` of the directions (2, K) and their ``_uniform_grid``, made once per
    set of directions (a proposer keeps its own for the episode)."""
    key = (thetas.dtype.str, thetas.tobytes())
    hit = _DIRECTIONS.get(key)
    if hit is None:
        d = np.stack([np.cos(thetas), np.sin(thetas)], axis=0)
        d.flags.writeable = False
        if len(_DIRECTIONS) > 8:
            _DIRECTIONS.clear()
        hit = _DIRECTIONS[key] = (d, _uniform_grid(thetas))
    return hit


def _uniform_grid(thetas: np.ndarray) -> tuple[float, float] | None:
    """``(first, step)`` when ``thetas`` ascend on a uniform grid (to far below the
    window margin) that the window search covers, else None (the dense tests then run):
    bins at most a quarter turn apart, and a fan inside [-3 pi, 3 pi] (a bearing's window
    is tried one turn round either way, no further)."""
    k_all = len(thetas)
    if k_all < 2 or k_all > MAX_DIRECTIONS or thetas.dtype != np.float64:
        return None
    first, step = float(thetas[0]), float(thetas[-1] - thetas[0]) / (k_all - 1)
    if not 0 < step <= math.pi / 2 \
            or not -3 * math.pi <= first <= float(thetas[-1]) <= 3 * math.pi:
        return None
    if not np.all(np.abs(thetas - (first + step * np.arange(k_all))) < 1e-9):
        return None
    return first, step


def _pruned_extremes(floor_pts: np.ndarray, obstacles: np.ndarray, d: np.ndarray,
                     grid: tuple[float, float], radius: float) -> tuple[np.ndarray, np.ndarray]:
    """``_dense_extreme`` of the floor and of the obstacles, bit for bit, testing only the
    (point, direction) pairs that can decide: the compiled corridor search where it was
    built (``agent/proposer.c``: each pair's along is the product's own value, so its
    largest is the extreme), else the pairs of :func:`_close_pairs`."""
    kern = compiled.kernels()
    if kern is not None and floor_pts.dtype == obstacles.dtype == np.float64 \
            and 0 < radius < 1e100 and grid[1] >= 1e-6 \
            and len(floor_pts) + len(obstacles) <= 1 << 28:
        near_b, best_b = kern.corridor_extremes(
            np.ascontiguousarray(floor_pts), np.ascontiguousarray(obstacles),
            np.ascontiguousarray(d[0]), np.ascontiguousarray(d[1]), grid[0], grid[1], radius)
        near = np.frombuffer(near_b, np.uint8).view(np.bool_)
        best = np.frombuffer(best_b, np.float64)
        return _with_near_points(floor_pts, obstacles, d, radius, near, best[:d.shape[1]].copy(),
                                 -best[d.shape[1]:])
    near, point, k_close = _close_pairs(floor_pts, obstacles, d, grid, radius)
    return _extremes_of(floor_pts, obstacles, d, radius, near, point, k_close)


def _close_pairs(floor_pts: np.ndarray, obstacles: np.ndarray, d: np.ndarray,
                 grid: tuple[float, float], radius: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The near points (a mask over the floor's, then the obstacles'), and the (point,
    slot) pairs that can hold a direction's extreme: slot k for the floor, ``K + k`` for
    the obstacles, in point order.

    Beyond 1.5 radii a point lies in a corridor only within ``h = asin(radius / distance)``
    of its bearing (behind it, along <= -radius): outside ``h + WINDOW_MARGIN`` its perp
    exceeds the radius by more than 1e-4 m, far above any rounding, so the windows may
    come from float32 arithmetic on the uniform grid (a superset of the pairs that pass).
    Within a window (under 42 degrees off the bearing) along is above 0.74 times the
    distance, so the along tests pass; a direction that is not the window's first or
    last lies almost a whole bin inside ``h``, so its perp test passes too. Only the two
    ends get the dense perp test (the same elementwise formula), and every pair between
    passes. A direction's extreme is then found from ``along`` computed elementwise
    (within ``CLOSE`` of the product's entry) and read, for the pairs that close to it,
    from the product of just their rows (``_product_rows``). Nearer points get the dense
    tests on every direction. Both clouds share the calls: an obstacle's nearest is
    minus the largest ``-along`` (negation is exact).
    """
    k_all = d.shape[1]
    n_floor = len(floor_pts)
    xy = np.concatenate((floor_pts.T, obstacles.T), axis=1)  # (2, N): x and y contiguous
    first, step = grid
    x32, y32 = xy.astype(np.float32)
    u = np.arctan2(y32, x32)  # bearing, then in bins of the grid
    u -= np.float32(first)
    u *= np.float32(1.0 / step)
    rho = np.hypot(x32, y32)
    # Near, not finite, or beyond float32: the dense tests below (as the compiled search).
    near = ~(rho > np.float32(1.5 * radius)) | ~np.isfinite(rho)
    np.divide(np.float32(radius), rho, out=rho)
    np.minimum(rho, np.float32(1.0), out=rho)
    hw = np.arcsin(rho)
    hw += np.float32(WINDOW_MARGIN)
    hw *= np.float32(1.0 / step)
    lo, hi = u - hw, u + hw
    period = np.float32(2 * np.pi / step)
    owner = np.arange(len(u))
    far_lo, far_hi = (lo, hi) if not near.any() else (lo[~near], hi[~near])
    if len(far_lo) and (far_lo.min() <= k_all - 1 - period or far_hi.max() >= period):
        # a window across +-pi:
        far = np.flatnonzero(~near)  # its other side too, as a window of its own
        lo = np.concatenate((lo, lo[far] + period, lo[far] - period))
        hi = np.concatenate((hi, hi[far] + period, hi[far] - period))
        owner = np.concatenate((owner, far, far))
        order = np.argsort(owner, kind="stable")  # point order: the floor's windows first
        owner, lo, hi = owner[order], lo[order], hi[order]
    np.ceil(lo, out=lo)
    np.maximum(lo, np.float32(0), out=lo)
    np.floor(hi, out=hi)
    np.minimum(hi, np.float32(k_all - 1), out=hi)
    empty = ~(lo <= hi)  # (or NaN)
    near_any = bool(near.any())
    if near_any:
        empty |= near[owner]  # the near points: below, on every direction
    lo[empty], hi[empty] = 0, 0
    split = int(np.searchsorted(owner, n_floor))  # windows of the floor, then of obstacles
    lo_k, hi_k = lo.astype(np.intp), hi.astype(np.intp)
    x, y = xy if len(owner) == len(u) else xy[:, owner]
    # A window's ends: the dense perp test (along is far above zero on the whole window).
    shrink_lo = np.abs(x * d[1].take(lo_k) - y * d[0].take(lo_k)) >= radius
    shrink_hi = np.abs(x * d[1].take(hi_k) - y * d[0].take(hi_k)) >= radius
    lo_k += shrink_lo  # each window shrinks past an end that fails;
    hi_k -= shrink_hi  # what is left passes throughout
    count = hi_k - lo_k
    count += 1
    count[empty] = 0
    np.maximum(count, 0, out=count)
    stops = np.cumsum(count)
    total = int(stops[-1])
    lo_k -= stops - count  # pair p of window w is direction p + lo_k[w] (this shifted lo_k)
    key = np.repeat(lo_k, count)
    key += np.arange(total)
    # Every pair left passes; which one holds a direction's extreme is found from
    # ``along`` computed elementwise (within CLOSE of the product's entry), and only
    # the pairs that close to it read the product's own entries.
    approx = np.repeat(x, count)
    approx *= d[0].take(key)
    py = np.repeat(y, count)
    py *= d[1].take(key)
    approx += py
    passing = None
    if step < FINE_STEP:  # bins finer than the margin: an inner direction may fail the perp
        perp = np.repeat(x, count)  # test, so every pair takes it (the dense formula)
        perp *= d[1].take(key)
        py = np.repeat(y, count)
        py *= d[0].take(key)
        perp -= py
        passing = np.abs(perp, out=perp) < radius
    cut = int(stops[split - 1]) if split else 0  # the floor's pairs, then the obstacles'
    np.negative(approx[cut:], out=approx[cut:])  # -along for the obstacles
    key[cut:] += k_all
    best = np.zeros(2 * k_all)
    best[k_all:] = -np.inf
    if passing is None:
        np.maximum.at(best, key, approx)
    else:
        np.maximum.at(best, key[passing], approx[passing])
    # A pair inside a window has |along| above 0.74 times its distance, so an along's
    # rounding is below 1e-15 * (1 + |extreme|) for any pair that comes close to it.
    best -= CLOSE * (1.0 + np.abs(best))
    is_close = approx >= best.take(key)
    if passing is not None:
        is_close &= passing
    close = np.flatnonzero(is_close)
    point = owner.take(np.searchsorted(stops, close, side="right"))
    return near, point, key.take(close)


def _extremes_of(floor_pts: np.ndarray, obstacles: np.ndarray, d: np.ndarray, radius: float,
                 near: np.ndarray, point: np.ndarray, k_close: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The extremes from the close pairs (:func:`_close_pairs`), read from the product,
    and the near points' dense tests."""
    k_all = d.shape[1]
    n_floor = len(floor_pts)
    out = np.zeros(2 * k_all)
    out[k_all:] = -np.inf
    f = int(np.searchsorted(point, n_floor))  # close pairs stay in point order
    if f:
        np.maximum.at(out, k_close[:f], _product_rows(floor_pts, point[:f], d, k_close[:f]))
    if f < len(point):
        k_o = k_close[f:] - k_all
        np.maximum.at(out, k_close[f:],
                      -_product_rows(obstacles, point[f:] - n_floor, d, k_o))
    return _with_near_points(floor_pts, obstacles, d, radius, near, out[:k_all], -out[k_all:])


def _with_near_points(floor_pts: np.ndarray, obstacles: np.ndarray, d: np.ndarray,
                      radius: float, near: np.ndarray, floor_out: np.ndarray,
                      nearest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The far points' extremes (``floor_out``, ``nearest``: written to) with the near
    points' dense tests on every direction."""
    n_floor = len(floor_pts)
    if near.any():  # the near points, every direction with the dense tests
        rows = np.flatnonzero(near)
        for sel, pts, is_floor in ((rows[rows < n_floor], floor_pts, True),
                                   (rows[rows >= n_floor] - n_floor, obstacles, False)):
            if len(sel):
                along = _product_rows(pts, sel, d)
                part = _dense_extreme(pts[sel], d, radius, floor=is_floor, along=along)
                if is_floor:
                    np.maximum(floor_out, part, out=floor_out)
                else:
                    np.minimum(nearest, part, out=nearest)
    return floor_out, nearest


def project(obs: Observation, xy: tuple[float, float], inv: np.ndarray | None = None
            ) -> tuple[float, float] | None:
    """Pixel of a floor point, or None behind the camera (``inv``: the inverse of
    ``obs.t_world_camera`` when the caller has it already)."""
    if inv is None:
        inv = fixedmath.rigid_inverse(obs.t_world_camera)
    # fixedmath.matmul's sums in Python floats (the same bits), for the three rows used.
    cam = fixedmath.matvec_floats(inv[:3].tolist(),
                                  [float(xy[0]), float(xy[1]), float(obs.pose.z), 1.0])
    if cam[2] <= 1e-6:
        return None
    k = obs.intrinsics
    return (round(float(k.fx * cam[0] / cam[2] + k.cx), 2),
            round(float(k.fy * cam[1] / cam[2] + k.cy), 2))


class ActionProposer:
    """Candidates for one frame; owns the exploration map and the turn-around cooldown."""

    def __init__(self, cfg: ProposerConfig, sim: SimConfig, exploration: ExplorationMap) -> None:
        self.cfg = cfg
        self.sim = sim
        self.exploration = exploration
        self.last_turn_around: int | None = None
        span = math.radians(cfg.fov_scale * sim.hfov_deg / 2.0)
        step = 2 * math.pi / cfg.rotation_bins
        n = int(math.floor(span / step))
        self.thetas = np.arange(-n, n + 1) * step
        self.last_r_free = np.zeros(len(self.thetas))

    def propose(self, obs: Observation, *, scale: float = 1.0, min_step: float = 0.0,
                blocked: tuple[float, ...] = ()) -> tuple[list[Candidate], PointCloud]:
        """Candidates (action 0 first when allowed); ``scale`` shrinks moves in precision mode.

        ``blocked`` holds world headings the body just failed to move along (an
        obstacle too close for the camera to see): arrows within
        ``BLOCKED_CONE`` of them are dropped.
        """
        cfg, pose = self.cfg, obs.pose
        cloud = ground_points(obs, self.sim, cfg.navigable_height_tol)
        r_free, obstacle = ray_distances(cloud, self.thetas, self.sim.agent_radius)
        self.last_r_free = r_free
        # The arrow's end keeps min_obstacle_clearance to the nearest obstacle on its ray.
        length = np.minimum(np.minimum(cfg.clip_frac * r_free, cfg.max_action_dist),
                            obstacle - cfg.min_obstacle_clearance)
        short = length if cfg.short_arrow_rule == "length" else r_free
        viable = (short > cfg.min_arrow_length) & (length >= cfg.min_action_dist)
        for heading in blocked:
            off = np.abs((pose.yaw + self.thetas - heading + np.pi) % (2 * np.pi) - np.pi)
            viable &= off >= BLOCKED_CONE
        thetas, lengths, r_frees = self.thetas.tolist(), length.tolist(), r_free.tolist()
        explored_at = self.exploration.explored
        rows = []
        for k in np.flatnonzero(viable).tolist():
            theta, r = thetas[k], lengths[k]
            yaw = pose.yaw + theta
            end = (pose.x + r * math.cos(yaw), pose.y + r * math.sin(yaw))
            rows.append((theta, r, r_frees[k], end, explored_at(*end)))
        # Unexplored first, then longer, then straighter: a fixed, total order.
        rows.sort(key=lambda t: (t[4], -round(t[1], 6), abs(t[0]), t[0]))
        kept: list[tuple[float, float, float, tuple[float, float], bool]] = []
        spacing = math.radians(cfg.min_arrow_spacing_deg) - 1e-9
        for row in rows:
            for other in kept:
                if abs(row[0] - other[0]) < spacing:
                    break
            else:
                kept.append(row)
        kept.sort(key=lambda t: -t[0])  # numbered left to right in the image
        cands = []
        inv = fixedmath.rigid_inverse(obs.t_world_camera)  # once per frame for every projection
        for i, (theta, r, rf, _, explored) in enumerate(kept, start=1):
            r_step = max(min_step, r * scale) if scale < 1.0 else r
            r_step = min(r_step, r)
            yaw = pose.yaw + theta
            end = (round(pose.x + r_step * math.cos(yaw), 4), round(pose.y + r_step * math.sin(yaw), 4))
            # theta stays the exact bin angle (k * 2 pi / bins): rounding it would make a
            # 30 deg bin 30.0000129 deg and cost an extra turn in the discrete step count.
            cands.append(Candidate(i, round(r_step, 4), theta, round(rf, 4), end,
                                   project(obs, end, inv), explored))
        if not cands:  # nothing viable: rotate in place to look elsewhere
            for i, theta in enumerate((DEFAULT_TURN, -DEFAULT_TURN), start=1):
                yaw = pose.yaw + theta
                mark = (pose.x + math.cos(yaw), pose.y + math.sin(yaw))
                cands.append(Candidate(i, 0.0, theta, 0.0,
                                       (round(pose.x, 4), round(pose.y, 4)), project(obs, mark, inv),
                                       False, "rotate"))
        cooled = (self.last_turn_around is None
                  or obs.step - self.last_turn_around > cfg.turn_around_cooldown)
        if cooled or all(c.kind == "rotate" for c in cands):
            cands.insert(0, Candidate(0, 0.0, math.pi, 0.0,
                                      (round(pose.x, 4), round(pose.y, 4)), None, False,
                                      "turn_around"))
        seen = []
        for t, rf in zip(thetas, r_frees, strict=True):
            if rf > 0:
                reach = min(cfg.explored_frac * rf, cfg.max_action_dist)
                seen.append((pose.x + reach * math.cos(pose.yaw + t),
                             pose.y + reach * math.sin(pose.yaw + t)))
        self.exploration.mark_rays(pose.x, pose.y, seen)
        return cands, cloud

    def note_action(self, step: int, candidate: Candidate | None) -> None:
        if candidate is not None and candidate.kind == "turn_around":
            self.last_turn_around = step
