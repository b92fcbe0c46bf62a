"""The topological map: memory nodes (pose, caption L_t, embedding s_t, target likelihood o_t)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from doraemon_replay.config import MemoryConfig
from doraemon_replay.vlm.commonsense import USUAL_ROOMS

ROOM_WORDS = ("bedroom", "bathroom", "kitchen", "living room", "dining room", "office", "hallway")
OBJECT_WORDS = tuple(sorted({c.replace("_", " ") for c in USUAL_ROOMS} | {"tv", "monitor", "couch"}))


def caption_keywords(caption: str, extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    """Object and room words found in a caption, in vocabulary order."""
    text = " " + _NOT_WORD.sub(" ", caption.lower().replace("_", " ")) + " "
    return tuple(w for w in _vocabulary(extra) if f" {w} " in text)


_NOT_WORD = re.compile(r"[^a-z ]+")


@lru_cache(maxsize=64)
def _vocabulary(extra: tuple[str, ...]) -> tuple[str, ...]:
    """The words looked for, in vocabulary order, once each, the empty word left out."""
    return tuple(w for w in dict.fromkeys((*OBJECT_WORDS, *ROOM_WORDS, *extra)) if w)


@dataclass
class MemoryNode:
    id: int
    step: int
    t_s: float
    x: float
    y: float
    yaw: float
    caption: str
    keywords: tuple[str, ...]
    embedding: np.ndarray  # float32, unit norm
    target_likelihood: float
    neighbors: list[int] = field(default_factory=list)

    def to_dict(self, *, with_embedding: bool = True) -> dict[str, object]:
        d: dict[str, object] = {
            "id": self.id, "step": self.step, "t_s": self.t_s, "x": self.x, "y": self.y,
            "yaw": self.yaw, "caption": self.caption, "keywords": list(self.keywords),
            "target_likelihood": self.target_likelihood, "neighbors": list(self.neighbors)}
        if with_embedding:
            d["embedding"] = self.embedding.tolist()  # the float32 values as floats, exactly
        return d


class TopologicalMap:
    """Nodes every ``update_interval`` steps or ``sample_distance`` metres; edges to the
    predecessor and to every node within ``connect_distance``."""

    def __init__(self, cfg: MemoryConfig) -> None:
        self.cfg = cfg
        self.nodes: list[MemoryNode] = []
        # Node positions in a buffer that doubles when full: an add is amortised O(1)
        # where restacking copied every position each time.
        self._xy = np.zeros((16, 2))

    def __len__(self) -> int:
        return len(self.nodes)

    def should_add(self, step: int, x: float, y: float) -> bool:
        if not self.nodes:
            return True
        last = self.nodes[-1]
        return (step - last.step >= self.cfg.update_interval
                or math.hypot(x - last.x, y - last.y) > self.cfg.sample_distance)

    def add(self, node: MemoryNode) -> MemoryNode:
        n = len(self.nodes)
        if n:
            xy = self._xy[:n]
            d = np.hypot(xy[:, 0] - node.x, xy[:, 1] - node.y)
            near = set(np.flatnonzero(d <= self.cfg.connect_distance).tolist())
            near.add(len(self.nodes) - 1)  # the predecessor
            node.neighbors = sorted(self.nodes[i].id for i in near)
            for i in near:
                self.nodes[i].neighbors.append(node.id)
        if n == len(self._xy):
            grown = np.zeros((2 * n, 2))
            grown[:n] = self._xy
            self._xy = grown
        self._xy[n] = (node.x, node.y)
        self.nodes.append(node)
        return node

    def edges(self) -> list[tuple[int, int]]:
        return sorted({(min(n.id, m), max(n.id, m)) for n in self.nodes for m in n.neighbors})
