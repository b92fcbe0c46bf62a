"""The four-level memory hierarchy: L3 observations -> L2 areas -> L1 rooms -> L0 environment.

L2 areas: complete-linkage clustering on ``w * spatial + (1 - w) * (1 - cos)``
with the adaptive threshold (x1.5 above 20 observations, x0.8 below 10).
Each area is labelled by keyword votes. L1 rooms: areas pre-clustered
spatially at ``room_cluster_distance`` and split by their labels. Each inner
node carries the normalised mean embedding, the centroid, the latest time,
the union of keywords and a convex-hull boundary, so retrieval scores every
level the same way.

Full linkage is O(n^2) in time and memory: above ``MAX_LINKAGE_NODES``
observations the L2 clustering and the L1 pre-clustering run independently
inside square spatial tiles of ``TILE_M`` metres, which bounds each linkage
(areas and rooms never straddle a tile edge). A :class:`HierarchyCache` (the
agent keeps one per episode) carries each tile's clustering and each member
set's summary from one rebuild to the next: only the tile a new observation
fell in is clustered again, so a rebuild costs about the same at 10 000 nodes
as at 2 000. With or without the cache the tree is the same, bit for bit.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.cluster.hierarchy import linkage
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist, squareform

from doraemon_replay.agent.memory import ROOM_WORDS, MemoryNode
from doraemon_replay.config import MemoryConfig
from doraemon_replay.numeric import fixedmath
from doraemon_replay.vlm.commonsense import room_votes

MAX_LINKAGE_NODES = 1500
TILE_M = 12.0


@dataclass
class HNode:
    """An inner node (area, room or root) or a leaf's stand-in with its summary."""

    id: str
    level: int
    children: list[str]
    embedding: np.ndarray
    x: float
    y: float
    t_s: float
    step: int
    keywords: tuple[str, ...]
    label: str
    hull: list[tuple[float, float]] = field(default_factory=list)

    def to_dict(self) -> dict[str, object]:
        return {"id": self.id, "level": self.level, "children": list(self.children),
                "x": self.x, "y": self.y, "t_s": self.t_s, "step": self.step,
                "keywords": list(self.keywords), "label": self.label,
                "hull": [list(p) for p in self.hull]}


@dataclass
class Hierarchy:
    nodes: dict[str, HNode]
    root: str
    built_at_step: int
    n_observations: int

    def children(self, node_id: str) -> list[HNode]:
        return [self.nodes[c] for c in self.nodes[node_id].children]

    def to_dict(self) -> dict[str, object]:
        return {"root": self.root, "built_at_step": self.built_at_step,
                "n_observations": self.n_observations,
                "nodes": [self.nodes[k].to_dict() for k in sorted(self.nodes, key=_order)]}


def _order(node_id: str) -> tuple[int, int]:
    level, _, idx = node_id.partition(":")
    return (int(level[1:]), int(idx))


def leaf_id(node: MemoryNode) -> str:
    return f"L3:{node.id}"


def _unit(v: np.ndarray) -> np.ndarray:
    n = fixedmath.norm(v)
    return (v / n).astype(np.float32) if n > 0 else v.astype(np.float32)


def _label(keywords: Sequence[str]) -> str:
    rooms = [k for k in keywords if k in ROOM_WORDS]
    votes = room_votes(k.replace(" ", "_") for k in keywords if k not in ROOM_WORDS)
    for r in rooms:
        votes[r.replace(" ", "_")] += 2.0  # type: ignore[assignment]
    if not votes:
        return "unknown"
    return sorted(votes.items(), key=lambda kv: (-kv[1], kv[0]))[0][0]


def _mean_rows(a: np.ndarray) -> np.ndarray:
    """``np.mean(a, axis=0)``: numpy's own sum and division (by an ``intp`` count, as there)
    without its wrapper, which costs more than the arithmetic on a few rows."""
    if a.dtype not in (np.float32, np.float64) or not len(a):
        return np.asarray(np.mean(a, axis=0))
    total: np.ndarray = np.add.reduce(a, axis=0)
    np.true_divide(total, np.intp(len(a)), out=total, casting="unsafe", subok=False)
    return total


def _mean(v: np.ndarray) -> float:
    """``float(v.mean())`` of a non-empty 1-D float64 array, likewise."""
    return float(np.add.reduce(v) / np.intp(len(v)))


def _summary(node_id: str, level: int, children: list[str], members: list[MemoryNode],
             label: str | None = None) -> HNode:
    xy = np.array([[m.x, m.y] for m in members])
    emb = _unit(_mean_rows(np.stack([m.embedding for m in members])))
    kw = tuple(dict.fromkeys(k for m in members for k in m.keywords))
    latest = max(members, key=lambda m: (m.t_s, m.step))
    return HNode(node_id, level, children, emb, _mean(xy[:, 0]), _mean(xy[:, 1]),
                 latest.t_s, latest.step, kw, label or _label(kw), _hull(xy))


def _unique_rows(xy: np.ndarray) -> np.ndarray:
    """``np.unique(xy, axis=0)`` for two columns, without its structured-array sort."""
    if len(xy) < 2:
        return xy
    xy = xy[np.lexsort((xy[:, 1], xy[:, 0]))]
    keep = np.ones(len(xy), dtype=bool)
    keep[1:] = (xy[1:, 0] != xy[:-1, 0]) | (xy[1:, 1] != xy[:-1, 1])
    return xy[keep]


def _hull(xy: np.ndarray) -> list[tuple[float, float]]:
    pts = _unique_rows(np.round(xy, 6))
    if len(pts) >= 3:
        try:
            hull = ConvexHull(pts)
            return [(float(p[0]), float(p[1])) for p in pts[hull.vertices]]
        except QhullError:
            pass
    return [(float(p[0]), float(p[1])) for p in pts]


def _cluster(groups: list[int], dist: np.ndarray, threshold: float) -> list[int]:
    """Complete-linkage labels for the rows of a square distance matrix, numbered by first row."""
    if len(groups) == 1:
        return [0]
    z = linkage(squareform(dist, checks=False), method="complete")
    raw = flat_clusters(z, threshold)
    first: dict[int, int] = {}
    for r in raw:
        first.setdefault(r, len(first))
    return [first[r] for r in raw]


def flat_clusters(z: np.ndarray, threshold: float) -> list[int]:
    """The partition of ``fcluster(z, t=threshold, criterion="distance")`` for a linkage
    matrix that :func:`linkage` made: each observation's label is the highest merge above
    it whose subtree joins nothing farther apart than ``threshold`` (its own index when
    there is none). The labels are other numbers than fcluster's, the clusters the same;
    fcluster's check of the matrix costs more than the cut at the sizes the agent has."""
    n = len(z) + 1
    up = list(range(2 * n - 1))  # each node's formed parent, itself when it has none
    worst: list[float] = []  # the largest merge distance in each merge's subtree
    for i, (a, b, dist, _) in enumerate(z.tolist()):
        a, b = int(a), int(b)
        w = max(dist, worst[a - n] if a >= n else dist, worst[b - n] if b >= n else dist)
        worst.append(w)
        if w <= threshold:
            up[a] = up[b] = n + i
    top = list(range(2 * n - 1))
    for node in range(2 * n - 2, -1, -1):  # a parent comes after its children
        if up[node] != node:
            top[node] = top[up[node]]
    return top[:n]


class HierarchyCache:
    """What one rebuild hands the next: each tile's areas and room pre-clustering, keyed by
    its member ids and the thresholds, and each member list's summary. An entry is used
    only while it holds the very same node objects; entries the last rebuild did not use
    are dropped, so the cache never outgrows the tree."""

    def __init__(self) -> None:
        self._old: dict[tuple[object, ...], tuple[list[MemoryNode], object]] = {}
        self._new: dict[tuple[object, ...], tuple[list[MemoryNode], object]] = {}
        self.root = _RootRows()

    def get(self, key: tuple[object, ...], members: list[MemoryNode]) -> object | None:
        hit = self._new.get(key) or self._old.get(key)
        if hit is None or len(hit[0]) != len(members) \
                or any(a is not b for a, b in zip(hit[0], members, strict=True)):
            return None
        self._new[key] = hit
        return hit[1]

    def put(self, key: tuple[object, ...], members: list[MemoryNode], value: object) -> None:
        self._new[key] = (members, value)

    def next_build(self) -> None:
        self._old, self._new = self._new, {}


class _RootRows:
    """The root's per-node data, extended as nodes are appended (nodes only ever are):
    positions and embeddings in growing arrays, the keyword union and the latest node."""

    def __init__(self) -> None:
        self.nodes: list[MemoryNode] = []
        self.xy = np.zeros((0, 2))
        self.emb: np.ndarray | None = None
        self.keywords: dict[str, None] = {}
        self.latest: MemoryNode | None = None

    def extend(self, nodes: list[MemoryNode]) -> bool:
        """Take in ``nodes`` (the old ones first, as before); False when that cannot be."""
        n0, n = len(self.nodes), len(nodes)
        if n0 > n or any(a is not b for a, b in zip(self.nodes, nodes[:n0], strict=True)):
            return False
        new = nodes[n0:]
        if not new:
            return n > 0
        emb = np.stack([m.embedding for m in new])
        if self.emb is not None and (emb.dtype != self.emb.dtype
                                     or emb.shape[1:] != self.emb.shape[1:]):
            return False  # np.stack over all of them would give another array
        if self.emb is None or n > len(self.emb):
            cap = max(2 * n, 64)
            grown_xy = np.zeros((cap, 2))
            grown_xy[:n0] = self.xy[:n0]
            grown = np.zeros((cap, *emb.shape[1:]), dtype=emb.dtype)
            if self.emb is not None:
                grown[:n0] = self.emb[:n0]
            self.xy, self.emb = grown_xy, grown
        self.xy[n0:n] = [[m.x, m.y] for m in new]
        self.emb[n0:n] = emb
        for m in new:
            for k in m.keywords:
                self.keywords.setdefault(k)
            if self.latest is None or (m.t_s, m.step) > (self.latest.t_s, self.latest.step):
                self.latest = m  # the first of equal ones stays, as max() keeps it
        self.nodes.extend(new)
        return True

    def summary(self, children: list[str]) -> HNode:
        """``_summary("L0:0", 0, children, nodes, "environment")``, from the rows."""
        n = len(self.nodes)
        assert self.emb is not None and self.latest is not None
        xy = self.xy[:n]
        emb = _unit(_mean_rows(self.emb[:n]))
        kw = tuple(self.keywords)
        return HNode("L0:0", 0, children, emb, _mean(xy[:, 0]), _mean(xy[:, 1]),
                     self.latest.t_s, self.latest.step, kw, "environment", _hull(xy))


def _ids(members: Sequence[MemoryNode]) -> tuple[int, ...]:
    return tuple(m.id for m in members)


def _summary_key(level: int, label: str | None,
                 members: Sequence[MemoryNode]) -> tuple[object, ...]:
    return ("summary", level, label, _ids(members))


def _renamed(hn: HNode, node_id: str, children: list[str]) -> HNode:
    return HNode(node_id, hn.level, children, hn.embedding, hn.x, hn.y, hn.t_s, hn.step,
                 hn.keywords, hn.label, hn.hull)


def _summary_cached(cache: HierarchyCache | None, node_id: str, level: int,
                    children: list[str], members: list[MemoryNode],
                    label: str | None = None) -> HNode:
    if cache is None:
        return _summary(node_id, level, children, members, label)
    key = _summary_key(level, label, members)
    hit = cache.get(key, members)
    if isinstance(hit, HNode):
        return _renamed(hit, node_id, children)
    hn = _summary(node_id, level, children, members, label)
    cache.put(key, members, hn)
    return hn


@dataclass
class _Part:
    """One independently clustered node set: its areas (with summaries, ids as first
    built) and, when the map is tiled, its rooms as area indices within the part."""

    areas: list[list[MemoryNode]]
    area_nodes: list[HNode]
    rooms: list[list[int]]
    room_nodes: list[HNode]
    keys: list[tuple[object, ...]]  # the summaries' cache keys, areas then rooms


def _build_part(part: list[MemoryNode], cfg: MemoryConfig, threshold: float,
                cache: HierarchyCache | None, *, rooms: bool) -> _Part:
    areas = _part_areas(part, cfg, threshold)
    area_nodes = [_summary_cached(cache, f"L2:{i}", 2, [leaf_id(m) for m in members], members)
                  for i, members in enumerate(areas)]
    keys: list[tuple[object, ...]] = [_summary_key(2, None, m) for m in areas]
    room_idx: list[list[int]] = []
    room_nodes: list[HNode] = []
    if rooms:
        for idx, label in _rooms(area_nodes, cfg):
            members = [m for i in idx for m in areas[i]]
            room_idx.append(idx)
            room_nodes.append(_summary_cached(cache, f"L1:{len(room_nodes)}", 1,
                                              [area_nodes[i].id for i in idx], members, label))
            keys.append(_summary_key(1, label, members))
    return _Part(areas, area_nodes, room_idx, room_nodes, keys)


def _rooms(areas: list[HNode], cfg: MemoryConfig) -> list[tuple[list[int], str]]:
    """Areas pre-clustered spatially and split by label: (area indices, label) per room,
    in the order of each room's first area."""
    pre = _room_labels(areas, cfg)
    rooms: dict[tuple[int, str], list[int]] = {}
    for i, a in enumerate(areas):
        rooms.setdefault((pre[i], a.label), []).append(i)
    return [(rooms[k], k[1]) for k in sorted(rooms, key=lambda k: min(rooms[k]))]


def _parts(nodes: list[MemoryNode]) -> list[list[MemoryNode]]:
    """The node sets clustered independently: all of them, or the spatial tiles."""
    if len(nodes) <= MAX_LINKAGE_NODES:
        return [nodes]
    tiles: dict[tuple[int, int], list[MemoryNode]] = {}
    for m in nodes:
        tiles.setdefault((math.floor(m.x / TILE_M), math.floor(m.y / TILE_M)), []).append(m)
    # nodes are sorted by id, so a tile's first member is its smallest id
    return [tiles[k] for k in sorted(tiles, key=lambda k: tiles[k][0].id)]


def _part_areas(part: list[MemoryNode], cfg: MemoryConfig,
                threshold: float) -> list[list[MemoryNode]]:
    xy = np.array([[m.x, m.y] for m in part])
    emb = np.stack([m.embedding for m in part]).astype(np.float64)
    spatial = squareform(pdist(xy)) if len(part) > 1 else np.zeros((1, 1))
    cos = np.clip(fixedmath.gram(emb), -1.0, 1.0)
    dist = cfg.spatial_weight * spatial + (1.0 - cfg.spatial_weight) * (1.0 - cos)
    np.fill_diagonal(dist, 0.0)
    labels = _cluster(list(range(len(part))), dist, threshold)
    groups: dict[int, list[MemoryNode]] = {}
    for m, lab in zip(part, labels, strict=True):
        groups.setdefault(lab, []).append(m)
    return [groups[k] for k in sorted(groups)]


def _threshold(n: int, cfg: MemoryConfig) -> float:
    factor = (cfg.adaptive_high_factor if n > cfg.adaptive_high_count
              else cfg.adaptive_low_factor if n < cfg.adaptive_low_count else 1.0)
    return cfg.l2_threshold * factor


def _areas(nodes: list[MemoryNode], cfg: MemoryConfig) -> list[list[MemoryNode]]:
    threshold = _threshold(len(nodes), cfg)
    return [a for part in _parts(nodes) for a in _part_areas(part, cfg, threshold)]


def _room_labels(areas: list[HNode], cfg: MemoryConfig) -> list[int]:
    xy = np.array([[a.x, a.y] for a in areas])
    spatial = squareform(pdist(xy)) if len(areas) > 1 else np.zeros((1, 1))
    return _cluster(list(range(len(areas))), spatial, cfg.room_cluster_distance)


def build_hierarchy(nodes: Sequence[MemoryNode], cfg: MemoryConfig, *, step: int,
                    cache: HierarchyCache | None = None) -> Hierarchy:
    """Rebuild the whole tree from the observation nodes (deterministic for equal inputs).

    ``cache`` (one per episode) makes the rebuild reuse what did not change since the last
    one; the tree is the same with or without it.
    """
    out: dict[str, HNode] = {}
    nodes = sorted(nodes, key=lambda m: m.id)
    threshold = _threshold(len(nodes), cfg)
    parts = _parts(list(nodes))
    tiled = len(parts) > 1  # rooms then stay inside their tile too
    areas: list[HNode] = []
    members_of: list[list[MemoryNode]] = []
    room_ids: list[str] = []
    for part in parts:
        key = ("part", threshold, cfg.spatial_weight, cfg.room_cluster_distance, tiled,
               _ids(part))
        hit = cache.get(key, part) if cache is not None else None
        memo = hit if isinstance(hit, _Part) else _build_part(part, cfg, threshold, cache,
                                                               rooms=tiled)
        if cache is not None and hit is None:
            cache.put(key, part, memo)
        elif cache is not None:  # its summaries stay at hand for when the part changes
            summaries = [*memo.area_nodes, *memo.room_nodes]
            members_all = [*memo.areas, *([m for i in idx for m in memo.areas[i]]
                                          for idx in memo.rooms)]
            for k, hn, members in zip(memo.keys, summaries, members_all, strict=True):
                cache.put(k, members, hn)
        base = len(areas)
        for j, (hn, members) in enumerate(zip(memo.area_nodes, memo.areas, strict=True)):
            if hn.id != f"L2:{len(areas)}":  # numbered afresh when an earlier part changed
                hn = memo.area_nodes[j] = _renamed(hn, f"L2:{len(areas)}", hn.children)
            out[hn.id] = hn
            areas.append(hn)
            members_of.append(members)
        for j, (idx, rn) in enumerate(zip(memo.rooms, memo.room_nodes, strict=True)):
            if rn.id != f"L1:{len(room_ids)}" or rn.children[0] != f"L2:{base + idx[0]}":
                rn = memo.room_nodes[j] = _renamed(rn, f"L1:{len(room_ids)}",
                                                   [f"L2:{base + i}" for i in idx])
            out[rn.id] = rn
            room_ids.append(rn.id)
    if not tiled:
        for idx, label in _rooms(areas, cfg):
            members = [m for i in idx for m in members_of[i]]
            hn = _summary_cached(cache, f"L1:{len(room_ids)}", 1, [areas[i].id for i in idx],
                                 members, label)
            out[hn.id] = hn
            room_ids.append(hn.id)
    if cache is not None and not cache.root.extend(list(nodes)):
        cache.root = _RootRows()  # another node list than last time: start afresh
        cache.root.extend(list(nodes))
    root = (cache.root.summary(room_ids) if cache is not None and nodes
            else _summary("L0:0", 0, room_ids, list(nodes), "environment"))
    out[root.id] = root
    if cache is not None:
        cache.next_build()
    return Hierarchy(out, root.id, step, len(nodes))


def area_label_counts(h: Hierarchy) -> Counter[str]:
    return Counter(n.label for n in h.nodes.values() if n.level == 2)
