"""Top-down retrieval over the hierarchy with the four-part score.

``S = w_sem S_sem + w_spa S_spa + w_key S_key + w_time S_time``:
``S_sem`` = (1 + cos) / 2 (paper) or cos clipped to [0, 1] (code);
``S_spa`` = exp(-d / 5) (paper) or 1 / (1 + d) (code), d in metres from the
agent; ``S_key`` = |T & K| / max(|T|, 1); ``S_time`` = exp(-dt / 600) over sim
seconds (paper) or 1 / (1 + 0.1 steps_ago) (code). Every term works (the
public code's spatial and time terms are always zero). Beam search keeps
``beam_width`` nodes per level from the root down; the leaves of the kept
areas, plus any node added since the last rebuild, are ranked and the best
``top_k`` returned with their breakdowns. Retrieval fails when the best
score is below ``failure_threshold``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from doraemon_replay.agent.hierarchy import Hierarchy, HNode, leaf_id
from doraemon_replay.agent.memory import MemoryNode
from doraemon_replay.config import RetrievalConfig
from doraemon_replay.numeric import fixedmath


@dataclass(frozen=True)
class Scored:
    id: str
    level: int
    score: float
    sem: float
    spa: float
    key: float
    time: float

    def to_dict(self) -> dict[str, object]:
        return {"id": self.id, "level": self.level, "score": self.score, "sem": self.sem,
                "spa": self.spa, "key": self.key, "time": self.time}


@dataclass(frozen=True)
class Query:
    embedding: np.ndarray
    keywords: tuple[str, ...]
    x: float
    y: float
    t_s: float
    step: int


@dataclass
class RetrievalResult:
    ranked: list[Scored]
    expanded: list[list[Scored]]  # the beam kept at each level, root's children first
    failed: bool

    @property
    def best(self) -> float | None:
        return self.ranked[0].score if self.ranked else None

    def to_dict(self) -> dict[str, object]:
        return {"ranked": [s.to_dict() for s in self.ranked],
                "expanded": [[s.to_dict() for s in lvl] for lvl in self.expanded],
                "failed": self.failed, "best": self.best}


def score(node: HNode | MemoryNode, node_id: str, level: int, q: Query,
          cfg: RetrievalConfig) -> Scored:
    q64, task, n_task = _prepared(q)
    cos = fixedmath.dot(node.embedding, q64)
    if cos > 1.0:  # np.clip to [-1, 1] of a scalar (a NaN stays NaN, as there)
        cos = 1.0
    elif cos < -1.0:
        cos = -1.0
    sem = (1.0 + cos) / 2.0 if cfg.semantic_form == "normalized" else min(1.0, max(0.0, cos))
    d = math.hypot(node.x - q.x, node.y - q.y)
    spa = math.exp(-d / cfg.spatial_scale) if cfg.spatial_form == "exp" else 1.0 / (1.0 + d)
    key = len(task.intersection(node.keywords)) / n_task
    if cfg.time_form == "exp":
        tim = math.exp(-max(0.0, q.t_s - node.t_s) / cfg.time_scale)
    else:
        tim = 1.0 / (1.0 + cfg.time_rate * max(0, q.step - node.step))
    total = cfg.w_sem * sem + cfg.w_spa * spa + cfg.w_key * key + cfg.w_time * tim
    return Scored(node_id, level, round(total, 12), round(sem, 12), round(spa, 12),
                  round(key, 12), round(tim, 12))


def _prepared(q: Query) -> tuple[np.ndarray, set[str], int]:
    """What the score takes from the query alone (its float64 embedding, its keyword set),
    worked out at its first score: a query is frozen and scored against many nodes."""
    got = q.__dict__.get("_prepared")
    if got is None:
        task = set(q.keywords)
        got = (q.embedding.astype(np.float64), task, max(len(task), 1))
        object.__setattr__(q, "_prepared", got)
    return got


def _rank(items: list[Scored]) -> list[Scored]:
    return sorted(items, key=lambda s: (-s.score, s.level, s.id))


def retrieve(hierarchy: Hierarchy | None, nodes: Sequence[MemoryNode], q: Query,
             cfg: RetrievalConfig) -> RetrievalResult:
    """Beam search from the root; nodes newer than the hierarchy are scored directly."""
    positional = all(nodes[i].id == i for i in (0, len(nodes) - 1)) if nodes else True
    by_leaf = None if positional else {leaf_id(n): n for n in nodes}

    def leaf(child: str) -> MemoryNode | None:
        if by_leaf is not None:
            return by_leaf.get(child)
        i = int(child[3:])
        return nodes[i] if 0 <= i < len(nodes) else None

    expanded: list[list[Scored]] = []
    leaves: dict[str, Scored] = {}
    if hierarchy is not None:
        frontier = [hierarchy.root]
        for level in (1, 2):
            scored = [score(c, c.id, level, q, cfg) for f in frontier for c in hierarchy.children(f)]
            kept = _rank(scored)[: cfg.beam_width]
            expanded.append(kept)
            frontier = [s.id for s in kept]
        for f in frontier:
            for child in hierarchy.nodes[f].children:
                n = leaf(child)
                if n is not None:
                    leaves[child] = score(n, child, 3, q, cfg)
    covered = hierarchy.n_observations if hierarchy is not None else 0
    for n in nodes[covered:]:  # added since the last rebuild: scored directly
        lid = leaf_id(n)
        leaves[lid] = score(n, lid, 3, q, cfg)
    ranked = _rank(list(leaves.values()))[: cfg.top_k]
    failed = not ranked or ranked[0].score < cfg.failure_threshold
    return RetrievalResult(ranked, expanded, failed)
