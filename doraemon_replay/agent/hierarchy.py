"""The four-level memory hierarchy: L3 observations -> L2 areas -> L1 rooms -> L0 environment.

L2 areas: complete-linkage clustering on ``w * spatial + (1 - w) * (1 - cos)``
with the adaptive threshold (x1.5 above 20 observations, x0.8 below 10).
Each area is labelled by keyword votes. L1 rooms: areas pre-clustered
spatially at ``room_cluster_distance`` and split by their labels. Each inner
node carries the normalised mean embedding, the centroid, the latest time,
the union of keywords and a convex-hull boundary, so retrieval scores every
level the same way.

Full linkage is O(n^2) in time and memory: above ``MAX_LINKAGE_NODES``
observations the L2 clustering runs independently inside square spatial tiles
of ``TILE_M`` metres, which bounds each linkage and keeps the rebuild near
linear in the number of nodes (areas never straddle a tile edge).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.distance import pdist, squareform

from doraemon_replay.agent.memory import ROOM_WORDS, MemoryNode
from doraemon_replay.config import MemoryConfig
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
    n = float(np.linalg.norm(v))
    return (v / n).astype(np.float32) if n > 0 else v.astype(np.float32)


def _label(keywords: Sequence[str]) -> str:
    rooms = [k for k in keywords if k in ROOM_WORDS]
    votes = room_votes(k.replace(" ", "_") for k in keywords if k not in ROOM_WORDS)
    for r in rooms:
        votes[r.replace(" ", "_")] += 2.0  # type: ignore[assignment]
    if not votes:
        return "unknown"
    return sorted(votes.items(), key=lambda kv: (-kv[1], kv[0]))[0][0]


def _summary(node_id: str, level: int, children: list[str], members: list[MemoryNode],
             label: str | None = None) -> HNode:
    xy = np.array([[m.x, m.y] for m in members])
    emb = _unit(np.mean(np.stack([m.embedding for m in members]), axis=0))
    kw = tuple(dict.fromkeys(k for m in members for k in m.keywords))
    latest = max(members, key=lambda m: (m.t_s, m.step))
    return HNode(node_id, level, children, emb, float(xy[:, 0].mean()), float(xy[:, 1].mean()),
                 latest.t_s, latest.step, kw, label or _label(kw), _hull(xy))


def _hull(xy: np.ndarray) -> list[tuple[float, float]]:
    pts = np.unique(np.round(xy, 6), axis=0)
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
    raw = fcluster(z, t=threshold, criterion="distance")
    first: dict[int, int] = {}
    for r in raw.tolist():
        first.setdefault(r, len(first))
    return [first[r] for r in raw.tolist()]


def _areas(nodes: list[MemoryNode], cfg: MemoryConfig) -> list[list[MemoryNode]]:
    n = len(nodes)
    factor = (cfg.adaptive_high_factor if n > cfg.adaptive_high_count
              else cfg.adaptive_low_factor if n < cfg.adaptive_low_count else 1.0)
    threshold = cfg.l2_threshold * factor
    if n > MAX_LINKAGE_NODES:
        tiles: dict[tuple[int, int], list[MemoryNode]] = {}
        for m in nodes:
            tiles.setdefault((int(np.floor(m.x / TILE_M)), int(np.floor(m.y / TILE_M))), []).append(m)
        parts = [tiles[k] for k in sorted(tiles, key=lambda k: min(m.id for m in tiles[k]))]
    else:
        parts = [nodes]
    areas: list[list[MemoryNode]] = []
    for part in parts:
        xy = np.array([[m.x, m.y] for m in part])
        emb = np.stack([m.embedding for m in part]).astype(np.float64)
        spatial = squareform(pdist(xy)) if len(part) > 1 else np.zeros((1, 1))
        cos = np.clip(emb @ emb.T, -1.0, 1.0)
        dist = cfg.spatial_weight * spatial + (1.0 - cfg.spatial_weight) * (1.0 - cos)
        np.fill_diagonal(dist, 0.0)
        labels = _cluster(list(range(len(part))), dist, threshold)
        groups: dict[int, list[MemoryNode]] = {}
        for m, lab in zip(part, labels, strict=True):
            groups.setdefault(lab, []).append(m)
        areas.extend(groups[k] for k in sorted(groups))
    return areas


def build_hierarchy(nodes: Sequence[MemoryNode], cfg: MemoryConfig, *, step: int) -> Hierarchy:
    """Rebuild the whole tree from the observation nodes (deterministic for equal inputs)."""
    out: dict[str, HNode] = {}
    nodes = sorted(nodes, key=lambda m: m.id)
    areas = _areas(list(nodes), cfg)
    area_nodes = []
    for i, members in enumerate(areas):
        hn = _summary(f"L2:{i}", 2, [leaf_id(m) for m in members], members)
        out[hn.id] = hn
        area_nodes.append((hn, members))
    xy = np.array([[a.x, a.y] for a, _ in area_nodes])
    spatial = squareform(pdist(xy)) if len(area_nodes) > 1 else np.zeros((1, 1))
    pre = _cluster(list(range(len(area_nodes))), spatial, cfg.room_cluster_distance)
    rooms: dict[tuple[int, str], list[int]] = {}
    for i, (a, _) in enumerate(area_nodes):
        rooms.setdefault((pre[i], a.label), []).append(i)
    room_ids = []
    for j, key in enumerate(sorted(rooms, key=lambda k: min(rooms[k]))):
        idx = rooms[key]
        members = [m for i in idx for m in area_nodes[i][1]]
        hn = _summary(f"L1:{j}", 1, [area_nodes[i][0].id for i in idx], members, key[1])
        out[hn.id] = hn
        room_ids.append(hn.id)
    root = _summary("L0:0", 0, room_ids, list(nodes), "environment")
    out[root.id] = root
    return Hierarchy(out, root.id, step, len(nodes))


def area_label_counts(h: Hierarchy) -> Counter[str]:
    return Counter(n.label for n in h.nodes.values() if n.level == 2)
