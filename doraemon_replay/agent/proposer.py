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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from doraemon_replay.agent.exploration import ExplorationMap
from doraemon_replay.config import ProposerConfig, SimConfig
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


_RAYS: dict[tuple[int, int, float, float, float, float], tuple[np.ndarray, np.ndarray]] = {}


def _pixel_rays(h: int, w: int, k: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """``(u * stride - cx) / fx`` and ``(v * stride - cy) / fy`` of the subsampled pixels,
    made once per image size and camera (the same values the per-frame formula gives)."""
    key = (h, w, k.fx, k.fy, k.cx, k.cy)
    hit = _RAYS.get(key)
    if hit is None:
        v, u = np.mgrid[0:h, 0:w]
        hit = ((u * DEPTH_STRIDE - k.cx) / k.fx, (v * DEPTH_STRIDE - k.cy) / k.fy)
        for a in hit:
            a.flags.writeable = False
        if len(_RAYS) > 8:
            _RAYS.clear()
        _RAYS[key] = hit
    return hit


def ground_points(obs: Observation, sim: SimConfig, tol: float) -> PointCloud:
    """Unproject the depth image; split points into floor and obstacles by height."""
    depth = np.asarray(obs.depth, dtype=np.float32)[::DEPTH_STRIDE, ::DEPTH_STRIDE]
    h, w = depth.shape
    ok = np.isfinite(depth) & (depth > 0)
    n_valid = int(ok.sum())
    if n_valid == 0:
        empty = np.zeros((0, 2))
        return PointCloud(empty, empty, 0)
    ru, rv = _pixel_rays(h, w, obs.intrinsics)
    z = depth[ok].astype(np.float64)
    # The rotation as R @ [x; y; z] (rows of x, y, z): the matrix product of the
    # (N, 3) @ R.T form transposed, bit for bit, and each world axis a contiguous row.
    rot = obs.t_world_camera[:3, :3] @ np.stack([ru[ok] * z, rv[ok] * z, z])
    t = obs.t_world_camera[:3, 3]
    dx = (rot[0] + t[0]) - obs.pose.x
    dy = (rot[1] + t[1]) - obs.pose.y
    height = (rot[2] + t[2]) - obs.pose.z
    c, s = math.cos(obs.pose.yaw), math.sin(obs.pose.yaw)
    floor = np.flatnonzero(np.abs(height) < tol)
    obstacle = np.flatnonzero((height >= tol) & (height <= sim.agent_height + 0.1))
    return PointCloud(_local(dx[floor], dy[floor], c, s), _local(dx[obstacle], dy[obstacle], c, s),
                      n_valid)


def _local(dx: np.ndarray, dy: np.ndarray, c: float, s: float) -> np.ndarray:
    """World offsets in the agent frame (x forward, y left), one row per point."""
    out = np.empty((len(dx), 2))
    np.add(c * dx, s * dy, out=out[:, 0])
    np.add(-s * dx, c * dy, out=out[:, 1])
    return out


def free_distances(cloud: PointCloud, thetas: np.ndarray, radius: float) -> np.ndarray:
    """Free distance along each direction: min(nearest obstacle - radius, farthest floor)."""
    return ray_distances(cloud, thetas, radius)[0]


def ray_distances(cloud: PointCloud, thetas: np.ndarray, radius: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(free distance, distance to the nearest obstacle)`` along each direction, in a
    corridor as wide as the body; the obstacle distance is ``inf`` where none was seen."""
    d = np.stack([np.cos(thetas), np.sin(thetas)], axis=0)  # (2, K)
    nearest = np.full(len(thetas), np.inf)
    if len(cloud.floor) == 0:
        return np.zeros(len(thetas)), nearest
    floor_reach = _corridor_extreme(cloud.floor, d, thetas, radius, floor=True)
    if len(cloud.obstacles):
        nearest = _corridor_extreme(cloud.obstacles, d, thetas, radius, floor=False)
        out = np.minimum(floor_reach, nearest - radius)
    else:
        out = floor_reach
    return np.maximum(out, 0.0), nearest


def _corridor_extreme(pts: np.ndarray, d: np.ndarray, thetas: np.ndarray, radius: float, *,
                      floor: bool) -> np.ndarray:
    """Per direction: the farthest floor point (0 if none) or the nearest obstacle point
    (inf if none) inside the body-wide corridor.

    Only the (point, direction) pairs that can lie in a corridor are tested: a point
    farther than 1.5 radii lies in one only within ``asin(radius / distance)`` of its
    bearing (plus a margin far above rounding), which is two or three of the directions
    instead of all of them. The tests themselves are the dense formulas' (``along`` from
    the same matrix product, ``perp`` elementwise), so the result is bit-identical to
    testing every pair.
    """
    along = pts @ d  # (N, K), exactly as the dense test computes it
    k_all = len(thetas)
    if k_all > 1 and not np.all(np.diff(thetas) > 0):  # the bearing windows need sorted thetas
        perp = np.abs(pts[:, :1] * d[1] - pts[:, 1:] * d[0])
        if floor:
            return np.where((perp < radius) & (along > 0), along, 0.0).max(axis=0)
        return np.where((perp < radius) & (along > -radius), along, np.inf).min(axis=0)
    x, y = np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])
    rho = np.sqrt(x * x + y * y)
    phi = np.arctan2(y, x)
    near = rho <= 1.5 * radius
    # Beyond 1.5 radii a point is in a corridor only within asin(radius / rho) of its
    # bearing (behind it, along <= -radius). The margin is far above rounding (a pair
    # outside it has perp >= radius + 7e-7 * rho) and far below a bin.
    half = np.arcsin(np.minimum(1.0, radius / np.maximum(rho, 1e-12))) + 1e-6
    lo = np.searchsorted(thetas, phi - half, side="left")
    hi = np.searchsorted(thetas, phi + half, side="right")
    lo[near], hi[near] = 0, k_all
    wraps = ~near & (np.abs(phi) + half > np.pi)  # windows across +-pi

    def extreme(sel: np.ndarray) -> np.ndarray:
        """The answer over the pairs of the points ``sel`` alone."""
        start, count, owner = lo[sel], hi[sel] - lo[sel], sel
        wrap = sel[wraps[sel]]
        if len(wrap):  # windows across +-pi: their other side too
            starts, counts, owners = [start], [count], [owner]
            for shift in (2 * np.pi, -2 * np.pi):
                w_lo = np.searchsorted(thetas, phi[wrap] + shift - half[wrap], side="left")
                w_hi = np.searchsorted(thetas, phi[wrap] + shift + half[wrap], side="right")
                starts.append(w_lo)
                counts.append(w_hi - w_lo)
                owners.append(wrap)
            start, count, owner = (np.concatenate(a) for a in (starts, counts, owners))
        keep = count > 0
        start, count, owner = start[keep], count[keep], owner[keep]
        total = int(count.sum())
        i = np.repeat(owner, count)
        flat = (np.repeat(owner * k_all + start - (np.cumsum(count) - count), count)
                + np.arange(total))
        k = flat - i * k_all
        a = along.ravel().take(flat)
        perp = np.abs(x.take(i) * d[1].take(k) - y.take(i) * d[0].take(k))
        if floor:
            ok = (perp < radius) & (a > 0)
            out = np.zeros(k_all)
            np.maximum.at(out, k[ok], a[ok])
            return out
        ok = (perp < radius) & (a > -radius)
        out = np.full(k_all, np.inf)
        np.minimum.at(out, k[ok], a[ok])
        return out

    n = len(pts)
    if n < 256:
        return extreme(np.arange(n))
    # Two passes, exact: the points likeliest to answer first (the farthest half of the
    # floor, the nearest third of the obstacles); a direction whose answer no other point
    # can beat is settled, and the other points are tested only where some direction of
    # their window is not. A floor point has along <= its distance; an obstacle point
    # beyond sqrt(2) radii inside a corridor has along > sqrt(distance^2 - radius^2).
    if floor:
        split = float(np.partition(rho, n // 2)[n // 2])
        first = rho >= split
        out = extreme(np.flatnonzero(first))
        settled = out >= split + BOUND_SLACK
    else:
        split = float(np.partition(rho, n // 3)[n // 3])
        first = rho <= split
        out = extreme(np.flatnonzero(first))
        beyond = math.sqrt(split * split - radius * radius) if split > 1.5 * radius else -math.inf
        settled = out < beyond - BOUND_SLACK
    if settled.all():
        return out
    open_dirs = np.concatenate([[0], np.cumsum(~settled)])
    rest = ~first & ((open_dirs[hi] - open_dirs[lo] > 0) | wraps)
    if not rest.any():
        return out
    other = extreme(np.flatnonzero(rest))
    both: np.ndarray = np.maximum(out, other) if floor else np.minimum(out, other)
    return both


BOUND_SLACK = 1e-9  # m: far above the rounding of a distance, far below any decision


def project(obs: Observation, xy: tuple[float, float], inv: np.ndarray | None = None
            ) -> tuple[float, float] | None:
    """Pixel of a floor point, or None behind the camera (``inv``: the inverse of
    ``obs.t_world_camera`` when the caller has it already)."""
    if inv is None:
        inv = np.linalg.inv(obs.t_world_camera)
    cam = inv @ np.array([xy[0], xy[1], obs.pose.z, 1.0])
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
        rows = []
        for k in np.flatnonzero(viable).tolist():
            theta = float(self.thetas[k])
            r = float(length[k])
            yaw = pose.yaw + theta
            end = (pose.x + r * math.cos(yaw), pose.y + r * math.sin(yaw))
            rows.append((theta, r, float(r_free[k]), end, self.exploration.explored(*end)))
        # Unexplored first, then longer, then straighter: a fixed, total order.
        rows.sort(key=lambda t: (t[4], -round(t[1], 6), abs(t[0]), t[0]))
        kept: list[tuple[float, float, float, tuple[float, float], bool]] = []
        spacing = math.radians(cfg.min_arrow_spacing_deg) - 1e-9
        for row in rows:
            if all(abs(row[0] - other[0]) >= spacing for other in kept):
                kept.append(row)
        kept.sort(key=lambda t: -t[0])  # numbered left to right in the image
        cands = []
        inv = np.linalg.inv(obs.t_world_camera)  # once per frame for every projection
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
        seen = [(pose.x + min(cfg.explored_frac * float(rf), cfg.max_action_dist)
                 * math.cos(pose.yaw + float(t)),
                 pose.y + min(cfg.explored_frac * float(rf), cfg.max_action_dist)
                 * math.sin(pose.yaw + float(t)))
                for t, rf in zip(self.thetas, r_free, strict=True) if rf > 0]
        self.exploration.mark_rays(pose.x, pose.y, seen)
        return cands, cloud

    def note_action(self, step: int, candidate: Candidate | None) -> None:
        if candidate is not None and candidate.kind == "turn_around":
            self.last_turn_around = step
