"""Pure metric functions shared by the agent and the evaluators.

Nothing here imports the simulator or the agent: these functions take plain
arrays and numbers, so they run the same on sim logs, replays and robot logs.
Formulas and their sources are in ``SPEC.md`` section 3.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from doraemon_replay.config import StuckConfig
from doraemon_replay.numeric import compiled, fixedmath
from doraemon_replay.types import Pose

_EPS = 1e-12


def spl(success: bool, shortest: float | None, path: float) -> float | None:
    """Success weighted by path length for one episode: ``S * l / max(p, l)``.

    ``None`` when there is no shortest path (a robot log without a goal).
    """
    if shortest is None or not math.isfinite(shortest):
        return None
    if not success:
        return 0.0
    denom = max(path, shortest)
    return 1.0 if denom <= _EPS else shortest / denom


def discrete_steps(
    action_type: str, r: float, theta: float, *, forward_step: float = 0.25,
    delta_theta_deg: float = 30.0,
) -> int:
    """Discrete-action steps equivalent to one polar action (SPEC.md section 3).

    ``stop -> 1``; otherwise ``max(ceil(r / forward_step) + ceil(|theta| / delta_theta), 1)``.
    A small tolerance keeps exact multiples (0.5 m / 0.25 m, a 30 deg bin stored as
    radians) from rounding up to one more step.
    """
    if action_type == "stop":
        return 1
    moves = math.ceil(r / forward_step - 1e-6) if r > 0 else 0
    turns = math.ceil(abs(math.degrees(theta)) / delta_theta_deg - 1e-6) if theta else 0
    return max(moves + turns, 1)


def path_length(xy: np.ndarray) -> float:
    """Sum of segment lengths of an ``(N, 2)`` polyline."""
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))


def path_eta(xy: np.ndarray) -> float:
    """Path efficiency ``|p_T - p_0| / sum |p_t - p_(t-1)|`` in [0, 1].

    No motion at all is the most stuck case: eta = 0, not a division by zero.
    """
    xy = np.asarray(xy, dtype=np.float64)
    return _eta(xy, path_length(xy))


def _eta(xy: np.ndarray, total: float) -> float:
    """:func:`path_eta` of a float64 polyline whose length is ``total``."""
    if total <= _EPS:
        return 0.0
    return float(min(1.0, np.hypot(*(xy[-1] - xy[0])) / total))


def path_rho(xy: np.ndarray, yaw: np.ndarray) -> float:
    """Rotation per metre ``sum |dtheta| / sum |dp|`` in rad/m.

    Turning without moving gives ``inf`` (logs store it as null); neither
    turning nor moving gives 0.
    """
    return _rho(yaw, path_length(xy))


def _rho(yaw: np.ndarray, total: float) -> float:
    """:func:`path_rho` of headings ``yaw`` along a path of length ``total``."""
    yaw = np.asarray(yaw, dtype=np.float64)
    turn = float(np.sum(np.abs(_wrap(np.diff(yaw))))) if len(yaw) > 1 else 0.0
    if total <= _EPS:
        return math.inf if turn > _EPS else 0.0
    return turn / total


def _wrap(a: np.ndarray) -> np.ndarray:
    wrapped: np.ndarray = (a + np.pi) % (2.0 * np.pi) - np.pi
    return wrapped


def covered_keys(xy: np.ndarray, cell: float) -> np.ndarray:
    """Unique int64 keys of the grid cells a polyline touches, sampled at a quarter cell."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) == 0:
        return np.zeros(0, dtype=np.int64)
    a, b = xy[:-1], xy[1:]
    n = np.maximum(1, np.ceil(np.hypot(*(b - a).T) / (cell / 4.0)).astype(np.int64))
    seg = np.repeat(np.arange(len(a)), n)
    # sample k of segment i at t = k / n_i, k = 1..n_i (vectorised over all segments)
    k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n) + 1
    t = (k / np.repeat(n, n))[:, None]
    pts = np.concatenate([xy[:1], a[seg] + t * (b[seg] - a[seg])]) if len(a) else xy[:1]
    idx = np.floor(pts / cell).astype(np.int64)
    return np.unique((idx[:, 0] << 32) + (idx[:, 1] & 0xFFFFFFFF))


def area_gain(window_xy: np.ndarray, history_xy: np.ndarray, cell: float) -> float:
    """Area (m^2) of cells the window's path covers that the earlier path had not."""
    new = np.setdiff1d(covered_keys(window_xy, cell), covered_keys(history_xy, cell),
                       assume_unique=True)
    return len(new) * cell * cell


class CoveredCells:
    """The cells :func:`covered_keys` gives for a polyline, kept as the polyline grows.

    Adding a point costs one segment's samples (the same arithmetic as
    :func:`covered_keys`, so the keys are identical), not the whole path's:
    a stuck window's area gain over a long history stays O(window) a step.
    """

    def __init__(self, cell: float) -> None:
        self.cell = cell
        self.keys: set[int] = set()
        self._last: np.ndarray | None = None

    def add(self, x: float, y: float) -> None:
        b = np.array([x, y], dtype=np.float64)
        if self._last is None:
            pts = b[None, :]
        else:
            a = self._last
            n = max(1, math.ceil(float(np.hypot(*(b - a))) / (self.cell / 4.0)))
            t = (np.arange(1, n + 1) / n)[:, None]
            pts = a + t * (b - a)
        idx = np.floor(pts / self.cell).astype(np.int64)
        self.keys.update(((idx[:, 0] << 32) + (idx[:, 1] & 0xFFFFFFFF)).tolist())
        self._last = b

    def gain(self, window_xy: np.ndarray) -> float:
        """:func:`area_gain` of ``window_xy`` over the points added so far."""
        new = sum(1 for k in covered_keys(window_xy, self.cell).tolist() if k not in self.keys)
        return new * self.cell * self.cell


@dataclass(frozen=True, slots=True)
class StuckWindow:
    """The stuck metrics of one window and its score (the code's points)."""

    eta: float
    rho: float  # may be inf
    path: float
    area_gain: float
    score: float


def stuck_window(
    xy: np.ndarray, yaw: np.ndarray, history_xy: np.ndarray | None, *, eta_threshold: float = 0.25,
    eta_points: float = 4.0, area_gain_threshold: float = 0.35, area_points: float = 3.0,
    area_cell: float = 0.25, rho_threshold: float = 2.0, rho_path_max: float = 0.5,
    rho_points: float = 3.0, history: CoveredCells | None = None,
) -> StuckWindow:
    """Score one window of poses: eta, rho on a short path, and the area gained.

    ``history`` (the earlier path's cells, kept incrementally) replaces ``history_xy``.
    """
    xy = np.asarray(xy, dtype=np.float64)
    length = path_length(xy)  # once: eta and rho divide by it
    eta = _eta(xy, length)
    rho = _rho(yaw, length)
    if history is not None:
        gain = history.gain(xy)
    elif history_xy is not None:
        gain = area_gain(xy, history_xy, area_cell)
    else:
        raise ValueError("stuck_window needs the earlier path: history_xy or history")
    score = 0.0
    if eta < eta_threshold:
        score += eta_points
    if gain < area_gain_threshold:
        score += area_points
    if length < rho_path_max and rho > rho_threshold:
        score += rho_points
    return StuckWindow(eta=eta, rho=rho, path=length, area_gain=gain, score=score)


def score_window(cfg: StuckConfig, xy: np.ndarray, yaw: np.ndarray,
                 history_xy: np.ndarray | None, *,
                 history: CoveredCells | None = None) -> StuckWindow:
    """:func:`stuck_window` with the thresholds and points of a stuck config."""
    return stuck_window(xy, yaw, history_xy, eta_threshold=cfg.eta_threshold,
                        eta_points=cfg.eta_points, area_gain_threshold=cfg.area_gain_threshold,
                        area_points=cfg.area_points, area_cell=cfg.area_cell,
                        rho_threshold=cfg.rho_threshold, rho_path_max=cfg.rho_path_max,
                        rho_points=cfg.rho_points, history=history)


@dataclass(frozen=True)
class StuckState:
    """What the stuck detector says after one update."""

    eta: float | None
    rho: float | None  # None for "no window yet" and for an infinite rho
    rho_infinite: bool
    area_gain: float | None
    score: float | None
    flag: bool

    def to_dict(self) -> dict[str, object]:
        return {"eta": self.eta, "rho": self.rho, "rho_infinite": self.rho_infinite,
                "area_gain": self.area_gain, "score": self.score, "flag": self.flag}


_NO_WINDOW = StuckState(None, None, False, None, None, False)


class StuckDetector:
    """Nav-Ensurance's stuck detector: the one the agent decides by and the evaluators
    measure with, so a log's stuck flags and eval's are the same step for step.

    Each update adds a pose (with ``unit = "memory_nodes"``, only a pose whose step added
    a memory node; other steps repeat the last state, as the authors' code does), scores
    the window of the last ``window`` poses against the path before it, and flags by
    ``rule``: ``consecutive`` windows at or above ``score_threshold``, or the mean of the
    last ``rolling_windows`` scores above it. :meth:`restart` (after an escape, or a pose
    jump) starts the windows over, so one stuck spell gives one escape.
    """

    def __init__(self, cfg: StuckConfig) -> None:
        self.cfg = cfg
        self.xy: list[tuple[float, float]] = []
        self.yaw: list[float] = []
        self.scores: list[float] = []
        self.run = 0
        self.last = _NO_WINDOW
        # The cells of the path before the window, kept as points leave it (O(1) a step,
        # the keys covered_keys gives the whole earlier path).
        self.history = CoveredCells(cfg.area_cell)
        self._history_len = 0

    def restart(self) -> None:
        """Forget the scores (after an escape) but keep the last pose."""
        self.scores.clear()
        self.run = 0
        self.xy = self.xy[-1:]
        self.yaw = self.yaw[-1:]
        self.history = CoveredCells(self.cfg.area_cell)
        self._history_len = 0

    def update(self, pose: Pose, *, node_added: bool) -> StuckState:
        """Fold in the pose of one step (``node_added``: the step added a memory node)."""
        cfg = self.cfg
        if cfg.unit == "memory_nodes" and not node_added:
            return self.last  # the code's rule moves on memory nodes, not steps
        self.xy.append((pose.x, pose.y))
        self.yaw.append(pose.yaw)
        if len(self.xy) < cfg.window:
            self.last = _NO_WINDOW
            return self.last
        while self._history_len < len(self.xy) - cfg.window:
            self.history.add(*self.xy[self._history_len])
            self._history_len += 1
        w = score_window(cfg, np.array(self.xy[-cfg.window:]), np.array(self.yaw[-cfg.window:]),
                         None, history=self.history)
        self.scores.append(w.score)
        if cfg.rule == "consecutive":
            self.run = self.run + 1 if w.score >= cfg.score_threshold else 0
            flag = self.run >= cfg.consecutive
        else:
            recent = self.scores[-cfg.rolling_windows:]
            flag = len(recent) == cfg.rolling_windows and sum(recent) / len(recent) > cfg.score_threshold
        inf = math.isinf(w.rho)
        self.last = StuckState(w.eta, None if inf else w.rho, inf, w.area_gain, w.score, flag)
        return self.last


def stuck_flags_consecutive(scores: Sequence[float | None], threshold: float, k: int) -> list[bool]:
    """The paper's rule: stuck where the last ``k`` window scores are all >= threshold.

    ``None`` marks a step whose window has not filled yet (never stuck).
    """
    flags: list[bool] = []
    run = 0
    for s in scores:
        run = run + 1 if (s is not None and s >= threshold) else 0
        flags.append(run >= k)
    return flags


def stuck_flags_rolling(scores: Sequence[float | None], threshold: float, n: int) -> list[bool]:
    """The authors' code's rule: stuck where the mean of the last ``n`` scores exceeds threshold."""
    flags: list[bool] = []
    recent: list[float] = []
    for s in scores:
        if s is None:
            recent.clear()
            flags.append(False)
            continue
        recent.append(s)
        del recent[:-n]
        flags.append(len(recent) == n and sum(recent) / n > threshold)
    return flags


def aori(r_overlap: float, d_norm: float, *, w_c: float = 0.8, w_d: float = 0.2) -> float:
    """``AORI = 1 - (w_c (1 - r_overlap)^2 + w_d (1 - d_norm))``; lower is better."""
    return 1.0 - (w_c * (1.0 - r_overlap) ** 2 + w_d * (1.0 - d_norm))


@functools.lru_cache(maxsize=16)
def _pixel_rays(h: int, w: int, stride: int, fx: float, fy: float, cx: float,
                cy: float) -> np.ndarray:
    """Camera-frame rays (z = 1) of the subsampled pixel grid, computed once per camera."""
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    rays = np.stack([(u * 1.0 - cx) / fx, (v * 1.0 - cy) / fy, np.ones(u.shape)], axis=-1)
    rays.setflags(write=False)
    return rays.reshape(-1, 3)


def cells_of_keys(keys: np.ndarray) -> np.ndarray:
    """The ``(N, 2)`` integer cells of keys made by :func:`visible_keys`."""
    keys = np.asarray(keys, dtype=np.int64)
    return np.stack([keys >> 32, (keys & 0xFFFFFFFF) - ((keys & 0x80000000) << 1)], axis=1)


def visible_keys(
    depth: np.ndarray, k: np.ndarray, t_world_camera: np.ndarray, *, grid: float,
    stride: int = 4, max_depth: float = 5.0,
) -> np.ndarray:
    """Sorted unique int64 keys of the ground-grid cells a depth image sees (see
    :func:`visible_cells`). ``depth`` may be metres (float) or, as logged, ``uint16``
    millimetres: only the subsampled pixels are converted, exactly as a whole image would be.
    """
    d = np.asarray(depth)
    h, w = d.shape
    stride = operator.index(stride)  # a float stride is refused, as slicing refuses it
    cols = _pixel_ray_columns(h, w, stride, float(k[0, 0]), float(k[1, 1]),
                              float(k[0, 2]), float(k[1, 2]))
    kern = compiled.kernels()
    if kern is not None and d.dtype == np.uint16 and d.flags.c_contiguous and d.flags.aligned \
            and t_world_camera.dtype == np.float64 and 0 < stride <= 1 << 24 \
            and max(h, w) <= 1 << 24:
        keys = _compiled_mm_keys(kern, d, cols, stride, float(max_depth), t_world_camera,
                                 grid)
        if keys is not None:
            return keys
    sub = d[::stride, ::stride].reshape(-1)
    if sub.dtype == np.uint16:
        # Millimetres: the metres of every possible value and whether it counts are two
        # tables, so a pixel costs two lookups (the values quantize.mm_to_depth gives).
        metres, usable = _mm_tables(float(max_depth))
        idx = np.flatnonzero(usable.take(sub))
        if not len(idx):
            return np.zeros(0, dtype=np.int64)
        zk = metres.take(sub.take(idx))
    else:
        z = sub.astype(np.float32).astype(np.float64)
        ok = np.isfinite(z) & (z > 0) & (z <= max_depth)
        if not np.any(ok):
            return np.zeros(0, dtype=np.int64)
        idx = np.flatnonzero(ok)
        zk = z[idx]
    # The rays times depth as rows (x, y, z), taken by index (faster than boolean
    # selections), and the rotation as R[:2] @ [x; y; z] in a fixed order of operations (no
    # BLAS, whose last bits depend on the CPU), with each world axis a contiguous row.
    pts = np.empty((3, len(idx)))
    for j in range(2):
        np.multiply(cols[j].take(idx), zk, out=pts[j])
    pts[2] = zk  # every ray's z is 1.0, and 1.0 * z is z
    world_xy = fixedmath.matmul(t_world_camera[:2, :3], pts)
    # floor((xy + t) / grid), each operation in place on the product's own rows
    for j in range(2):
        row = world_xy[j]
        np.add(row, t_world_camera[j, 3], out=row)
        np.divide(row, grid, out=row)
        np.floor(row, out=row)
    return _unique_keys(world_xy[0].astype(np.int64), world_xy[1].astype(np.int64))


def _compiled_mm_keys(kern: ModuleType, d: np.ndarray, cols: tuple[np.ndarray, ...],
                      stride: int, max_depth: float, t_world_camera: np.ndarray,
                      grid: float) -> np.ndarray | None:
    """:func:`visible_keys` of a C-contiguous millimetre image with the compiled passes
    before and after the rotation (the same fixed-order product): the same keys;
    None where a cell lies beyond 32 bits (numpy's path decides those)."""
    h, w = d.shape
    metres, usable = _mm_tables(max_depth)
    buf = np.empty(3 * len(cols[0]))
    n = kern.mm_points(d, h, w, stride, cols[0], cols[1], metres, usable.view(np.uint8), buf)
    if not n:
        return np.zeros(0, dtype=np.int64)
    world_xy = fixedmath.matmul(t_world_camera[:2, :3], buf[:3 * n].reshape(3, n))
    got = kern.cell_keys(np.ascontiguousarray(world_xy, dtype=np.float64),
                         float(t_world_camera[0, 3]), float(t_world_camera[1, 3]), float(grid))
    return None if got is None else np.frombuffer(got, dtype=np.int64).copy()


@functools.lru_cache(maxsize=4)
def _mm_tables(max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """For every ``uint16`` millimetre value: its metres as float64 (float32 mm / 1000, as
    quantize.mm_to_depth computes them, widened) and whether a pixel of it is usable
    (finite, > 0, <= ``max_depth``)."""
    metres = (np.arange(65536, dtype=np.uint16).astype(np.float32)
              / np.float32(1000.0)).astype(np.float64)
    usable = np.isfinite(metres) & (metres > 0) & (metres <= max_depth)
    metres.setflags(write=False)
    usable.setflags(write=False)
    return metres, usable


def _unique_keys(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """``np.unique((ix << 32) + (iy & 0xFFFFFFFF))``: a step sees a few hundred cells
    of a small box, so the cells are marked in the box and only those are sorted."""
    x0, y0 = int(ix.min()), int(iy.min())
    width, height = int(iy.max()) - y0 + 1, int(ix.max()) - x0 + 1
    if width * height > 4 * len(ix) + 4096:  # a sparse box: sorting is cheaper
        return np.unique((ix << 32) + (iy & 0xFFFFFFFF))
    seen = np.zeros(width * height, dtype=bool)
    flat = ix - x0  # in place from here: one temporary instead of three
    flat *= width
    flat += iy
    flat -= y0
    seen[flat] = True
    cell = np.flatnonzero(seen)
    keys = ((cell // width + x0) << 32) + ((cell % width + y0) & 0xFFFFFFFF)
    keys.sort()  # negative iy sort after positive ones within a column, as in np.unique
    return keys


@functools.lru_cache(maxsize=16)
def _pixel_ray_columns(h: int, w: int, stride: int, fx: float, fy: float, cx: float,
                       cy: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_pixel_rays` as three contiguous columns (x, y, z)."""
    rays = _pixel_rays(h, w, stride, fx, fy, cx, cy)
    x, y, z = (np.ascontiguousarray(rays[:, j]) for j in range(3))
    for c in (x, y, z):
        c.setflags(write=False)
    return x, y, z


def visible_cells(
    depth: np.ndarray, k: np.ndarray, t_world_camera: np.ndarray, *, grid: float,
    stride: int = 4, max_depth: float = 5.0,
) -> np.ndarray:
    """Integer ``(N, 2)`` ground-grid cells seen by a depth image (unique, sorted).

    ``k`` is the 3x3 intrinsic matrix, ``t_world_camera`` the 4x4 camera pose
    (OpenCV axes). Pixels are subsampled by ``stride``; invalid or far depth is
    ignored. Each valid pixel is unprojected and dropped onto the floor plane.
    """
    keys = visible_keys(depth, k, t_world_camera, grid=grid, stride=stride, max_depth=max_depth)
    if len(keys) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    return cells_of_keys(keys)


class AoriPaper:
    """The paper's AORI over the camera's visible region, one update per step.

    ``r_overlap`` at step t is the share of earlier steps whose visible region
    shares at least ``explore_threshold`` cells with step t's;
    ``d_norm = min(1, N_obs / lambda)``, ``N_obs`` the cells seen at least
    ``explore_threshold`` times, ``lambda = eta * |A_t| / map_area * t``.

    No loop over earlier steps: every cell seen so far has a compact index (found
    by ``searchsorted`` in the sorted keys), a count, and a bit set of the steps
    that saw it, so a step's overlap with each earlier step is a column sum of the
    bit sets of its own cells.
    """

    def __init__(self, *, grid: float = 0.1, explore_threshold: int = 3, density_eta: float = 0.8,
                 map_size_m: float = 50.0, w_c: float = 0.8, w_d: float = 0.2) -> None:
        self.grid = grid
        self.threshold = explore_threshold
        self.eta = density_eta
        self.map_area = map_size_m * map_size_m
        self.w_c, self.w_d = w_c, w_d
        self.reset()

    def reset(self) -> None:
        self._known = np.zeros(0, dtype=np.int64)  # sorted keys of every cell seen
        self._slot = np.zeros(0, dtype=np.int64)  # their compact indices
        self._counts = np.zeros(0, dtype=np.int64)  # by compact index: steps that saw it
        self._bits = np.zeros((0, 1), dtype=np.uint8)  # by compact index: which steps
        self._n_cells = 0
        self._n_obs = 0  # cells seen at least ``threshold`` times
        self.steps = 0
        self.r_overlap = 0.0
        self.d_norm = 0.0

    @staticmethod
    def _keys(cells: np.ndarray) -> np.ndarray:
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        return np.unique((cells[:, 0] << 32) + (cells[:, 1] & 0xFFFFFFFF))

    def update(self, cells: np.ndarray) -> float:
        """Add one step's visible cells; return the AORI after it."""
        return self.update_keys(self._keys(cells))

    def update_keys(self, keys: np.ndarray) -> float:
        """:meth:`update` with sorted unique keys (:func:`visible_keys`)."""
        kern = compiled.kernels()
        if kern is not None and keys.dtype == np.int64 and keys.ndim == 1 \
                and keys.flags.c_contiguous and keys.flags.aligned:
            return self._update_compiled(kern, keys)
        t = self.steps + 1
        pos = np.searchsorted(self._known, keys)
        found = pos < len(self._known)
        found[found] = self._known[pos[found]] == keys[found]
        old = self._slot[pos[found]]
        if t > 1:  # earlier steps are bits 0 .. t - 2
            rows = self._bits[old, : (t - 2) // 8 + 1]
            shared = np.unpackbits(rows, axis=1, bitorder="little").sum(axis=0)[: t - 1]
            self.r_overlap = int(np.count_nonzero(shared >= self.threshold)) / (t - 1)
        new_keys = keys[~found]
        n_old, n_new = self._n_cells, len(new_keys)
        fresh = np.arange(n_old, n_old + n_new, dtype=np.int64)
        if n_new:  # np.insert of both at once: the merged places are found once
            where = pos[~found]
            where += np.arange(n_new)  # keys ascend, so each goes after the ones before it
            keep = np.ones(n_old + n_new, dtype=bool)
            keep[where] = False
            known = np.empty(n_old + n_new, dtype=np.int64)
            known[where] = new_keys
            known[keep] = self._known
            slot = np.empty(n_old + n_new, dtype=np.int64)
            slot[where] = fresh
            slot[keep] = self._slot
            self._known, self._slot = known, slot
        byte, bit = divmod(t - 1, 8)
        self._grow(n_old + n_new, byte)
        mine = np.concatenate([old, fresh])
        self._bits[mine, byte] |= np.uint8(1 << bit)
        self._counts[mine] += 1
        self._n_obs += int(np.count_nonzero(self._counts[mine] == self.threshold))
        self._n_cells = n_old + n_new
        return self._finish(t)


    def _update_compiled(self, kern: ModuleType, keys: np.ndarray) -> float:
        """:meth:`update_keys` with the merge, the overlaps and the counts in one compiled
        pass (integers throughout: the same state and the same AORI)."""
        t = self.steps + 1
        self._grow(self._n_cells + len(keys), (t - 1) // 8)
        n_all = self._n_cells + len(keys)
        known, slot = np.empty(n_all, dtype=np.int64), np.empty(n_all, dtype=np.int64)
        n_new, overlapping, reached = kern.aori_step(
            self._known, self._slot, self._bits, self._bits.shape[1], self._counts, keys, t,
            self.threshold, known, slot)
        self._known, self._slot = known[:self._n_cells + n_new], slot[:self._n_cells + n_new]
        if t > 1:
            self.r_overlap = overlapping / (t - 1)
        self._n_obs += reached
        self._n_cells += n_new
        return self._finish(t)

    def _finish(self, t: int) -> float:
        """Step ``t`` counted in: its density term and the AORI after it."""
        self.steps = t
        observed_area = self._n_cells * self.grid * self.grid
        lam = self.eta * observed_area / self.map_area * t
        self.d_norm = min(1.0, self._n_obs / lam) if lam > 0 else 0.0
        return aori(self.r_overlap, self.d_norm, w_c=self.w_c, w_d=self.w_d)

    def _grow(self, cells: int, byte: int) -> None:
        """Room in the bit sets and counts for ``cells`` cells and step byte ``byte``."""
        if cells > len(self._bits) or byte >= self._bits.shape[1]:
            grown = np.zeros((max(2 * len(self._bits), cells, 1024),
                              max(self._bits.shape[1], 2 * (byte + 1))), dtype=np.uint8)
            grown[: len(self._bits), : self._bits.shape[1]] = self._bits
            self._bits = grown
            counts = np.zeros(len(grown), dtype=np.int64)
            counts[: len(self._counts)] = self._counts
            self._counts = counts


class AoriPosition:
    """The authors' code's AORI over a disk around the position (works on odometry alone).

    The disk radius in cells is ``int(radius / grid)`` as the code computes it
    (``int(0.6 / 0.2) == 2`` in floating point). ``r_overlap`` is the share of
    visited cells visited more than once; ``d_norm = min(1, steps / cells / 10)``.
    """

    def __init__(self, *, grid: float = 0.2, radius: float = 0.6, w_c: float = 0.8,
                 w_d: float = 0.2) -> None:
        self.grid = grid
        self.cells_radius = int(radius / grid)
        r = self.cells_radius
        dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
        keep = dx * dx + dy * dy <= r * r
        self._disk = np.stack([dx[keep], dy[keep]], axis=1)
        self.w_c, self.w_d = w_c, w_d
        self.reset()

    def reset(self) -> None:
        self._counts: dict[tuple[int, int], int] = {}
        self._revisited = 0
        self.steps = 0
        self.r_overlap = 0.0
        self.d_norm = 0.0

    @property
    def counts(self) -> Mapping[tuple[int, int], int]:
        """Visits per grid cell ``(ix, iy)`` so far (read-only, for views)."""
        return self._counts

    def update(self, x: float, y: float) -> float:
        """Add one step's position; return the AORI after it."""
        self.steps += 1
        centre = np.array([math.floor(x / self.grid), math.floor(y / self.grid)], dtype=np.int64)
        for cx, cy in (self._disk + centre).tolist():
            c = self._counts.get((cx, cy), 0) + 1
            self._counts[(cx, cy)] = c
            if c == 2:
                self._revisited += 1
        cells = len(self._counts)
        revisited = self._revisited
        self.r_overlap = revisited / cells
        self.d_norm = min(1.0, self.steps / cells / 10.0)
        return aori(self.r_overlap, self.d_norm, w_c=self.w_c, w_d=self.w_d)
