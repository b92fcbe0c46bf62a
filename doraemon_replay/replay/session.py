"""Rebuilding an agent from a log: its config, task, seeds, cached answers and embeddings."""

from __future__ import annotations

import contextlib
import dataclasses
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.embedders import TextEmbedder
from doraemon_replay.errors import CheckFailed, InputError
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.schema import EMBEDDING, MEMORY, VLM
from doraemon_replay.log.writer import embedding_from
from doraemon_replay.types import Task
from doraemon_replay.vlm.cache import CachedVlm, ResponseCache
from doraemon_replay.vlm.keys import base_payload, canonical, request_key
from doraemon_replay.vlm.types import Source, VlmBackend, VlmRequest, VlmResponse
from doraemon_replay.world.parts import detector_labels


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the agent's small matrix products on one BLAS thread.

    The agent's products are small (thousands of points by a few columns): a BLAS
    thread pool only adds hand-offs, which cost milliseconds on a busy machine. The
    results are the same (the pool splits rows and columns, never a dot product).
    """
    global _CONTROLLER
    if _CONTROLLER is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - threadpoolctl is a core dependency
            yield
            return
        _CONTROLLER = ThreadpoolController()  # finding the libraries is the slow part: once
    with _CONTROLLER.limit(limits=1, user_api="blas"):
        yield


_CONTROLLER: Any = None


class EmbeddingMiss(CheckFailed):
    """Replay asked to embed a text the log never embedded."""


class LoggedEmbedder:
    """Embeddings served from the log, by the exact text embedded; no model is loaded."""

    def __init__(self, vectors: dict[str, np.ndarray], name: str,
                 fallback: TextEmbedder | None = None) -> None:
        self.vectors = vectors
        self.name = name
        self.fallback = fallback
        self.stand_in = False
        self.dim = next(iter(vectors.values())).size if vectors else 0
        self.misses: list[str] = []

    def embed(self, text: str) -> np.ndarray:
        if text in self.vectors:
            return self.vectors[text].copy()
        self.misses.append(text)
        if self.fallback is not None:
            return self.fallback.embed(text)
        if self.stand_in and self.vectors:
            # What-if runs continue on the last logged embedding and count the miss.
            return next(reversed(self.vectors.values())).copy()
        raise EmbeddingMiss(f"embedding miss: the log never embedded {text[:60]!r} (a caption "
                            "or query changed; resim with --vlm-cache fallback --vlm NAME "
                            "computes new ones)")


class WhatIfVlm:
    """For what-if runs: a changed request gets the logged answer of the same step and role
    (in call order) and is counted as needing a new VLM answer; with an ``answerer`` (the
    stand-in) the changed request is answered by it instead, so the decision can change."""

    name = "what-if"
    source: Source = "cache"

    def __init__(self, records: Iterable[dict[str, Any]], answerer: VlmBackend | None = None
                 ) -> None:
        self.answerer = answerer
        self.records = list(records)
        self.by_key = {r["key"]: r for r in self.records}
        self.by_step: dict[tuple[Any, str], list[dict[str, Any]]] = defaultdict(list)
        for r in self.records:
            self.by_step[(r.get("step"), r["role"])].append(r)
        self._used: dict[tuple[Any, str], int] = defaultdict(int)
        self._seen: dict[str, int] = defaultdict(int)
        self.misses: list[dict[str, Any]] = []

    def new_episode(self) -> None:
        self._used.clear()
        self._seen.clear()

    def generate(self, request: VlmRequest) -> VlmResponse:
        base = canonical(base_payload(request))
        key = request_key(request, self._seen[base])
        self._seen[base] += 1
        slot = (request.step, request.role)
        n = self._used[slot]
        self._used[slot] += 1
        hit = self.by_key.get(key)
        if hit is None:
            same = self.by_step.get(slot, [])
            hit = same[n] if n < len(same) else (same[-1] if same else None)
            self.misses.append({"step": request.step, "role": request.role, "key": key,
                                "prompt": request.prompt, "answered": hit is not None,
                                "logged_prompt": hit["prompt"] if hit is not None else None,
                                "answered_by": self.answerer.name if self.answerer else "log"})
            if self.answerer is not None:
                answer = self.answerer.generate(dataclasses.replace(request, cache_key=key))
                return dataclasses.replace(answer, key=key)
        text = str(hit["answer"]) if hit is not None else ""
        return VlmResponse(text=text, source="cache", model=request.model, key=key)


@dataclass
class Rebuilt:
    config: Config
    task: Task
    seed: int
    model: str
    embedder: LoggedEmbedder | None
    vlm_records: list[dict[str, Any]]
    labels: dict[int, str] | None = None  # the detector's classes (sim logs: from the house)
    rebuilds: dict[Any, Any] = dataclasses.field(default_factory=dict)  # step -> logged tree


def rebuild(log: EpisodeLog, overrides: Iterable[str] = ()) -> Rebuilt:
    logged = log.logged_config
    if logged is None:
        raise InputError(f"{log.path}: the log holds no agent config, so there is no agent to replay")
    config = apply_overrides(logged, overrides)
    task = log.task or Task("")
    seed = log.seeds.episode_seed or 0
    model = log.vlm_model or ""
    vectors: dict[str, np.ndarray] = {}
    records: list[dict[str, Any]] = []
    rebuilds: dict[Any, Any] = {}
    for m in log.messages([EMBEDDING, VLM, MEMORY]):  # one pass over the chunks for all
        if m.topic == VLM:
            records.append(m.data)
        elif m.topic == MEMORY:
            if isinstance(m.data, dict) and m.data.get("kind") == "rebuild":
                rebuilds[m.data.get("step")] = m.data.get("tree")
        elif "text" in m.data:
            vectors[m.data["text"]] = embedding_from(m.data)
    name = log.embedder or "logged"
    emb = LoggedEmbedder(vectors, name) if config.ablation.dorsal_stream else None
    house = log.house  # a malformed spec is an input error naming the log
    try:
        labels = detector_labels(house) if house is not None else None
    except (TypeError, ValueError) as exc:  # an edited or damaged house spec
        raise InputError(f"{log.path}: the metadata's house spec is malformed ({exc}); "
                         "'doraemon doctor' lists what is wrong") from None
    return Rebuilt(config, task, seed, model, emb, records, labels, rebuilds)


def replay_agent(rb: Rebuilt, answerer: VlmBackend | None = None) -> tuple[Agent, WhatIfVlm]:
    """An agent answered from the log: cache hits by key; a miss (a changed request) gets the
    logged answer of the same step and role and is recorded, so the step completes and the
    replay can name the decision field that changed first. With an ``answerer`` (what-ifs
    with ``--vlm standin``) misses are answered by it, from each frame's perception."""
    standin = WhatIfVlm(rb.vlm_records, answerer)
    vlm = CachedVlm(standin, ResponseCache(rb.vlm_records), mode="fallback")
    if rb.embedder is not None:
        rb.embedder.stand_in = True
    labels = rb.labels if answerer is not None else None
    return Agent(rb.config, vlm, rb.embedder, model=rb.model, labels=labels), standin
