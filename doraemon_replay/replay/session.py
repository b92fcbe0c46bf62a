"""Rebuilding an agent from a log: its config, task, seeds, cached answers and embeddings."""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.errors import CheckFailed, InputError
from doraemon_replay.log.bundles import step_bundles
from doraemon_replay.log.reader import EpisodeLog, Message, observation_from
from doraemon_replay.log.records import EmbeddingRecord, MemoryRecord, StepRecord, VlmRecord
from doraemon_replay.log.schema import CALIBRATION, DEPTH, EMBEDDING, MEMORY, RGB, VLM
from doraemon_replay.types import Observation, Task
from doraemon_replay.vlm.cache import CachedVlm, ResponseCache
from doraemon_replay.vlm.embedders import TextEmbedder
from doraemon_replay.vlm.keys import (
    FRAME_HASHES,
    Prehashed,
    base_payload,
    canonical,
    prehash,
    request_key,
)
from doraemon_replay.vlm.types import Source, VlmBackend, VlmRequest, VlmResponse
from doraemon_replay.world.parts import detector_labels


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
        # Streamed replay: read the rest of the log before calling a text a miss, and note
        # what was served so the pass can check it against the whole file.
        self.before_miss: Callable[[], bool] | None = None
        self.served: dict[str, np.ndarray] | None = None

    def embed(self, text: str) -> np.ndarray:
        if text not in self.vectors and self.before_miss is not None:
            self.before_miss()
        if text in self.vectors:
            if self.served is not None:
                self.served[text] = self.vectors[text]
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

    def __init__(self, records: Iterable[VlmRecord], answerer: VlmBackend | None = None
                 ) -> None:
        self.answerer = answerer
        self.load(records)
        self._used: dict[tuple[Any, str], int] = defaultdict(int)
        self._seen: dict[str, int] = defaultdict(int)
        self.misses: list[dict[str, Any]] = []

    def load(self, records: Iterable[VlmRecord]) -> None:
        """Answer from these records (replacing any loaded before)."""
        self.records: list[VlmRecord] = []
        self.by_key: dict[str, VlmRecord] = {}
        self.by_step: dict[tuple[Any, str], list[VlmRecord]] = defaultdict(list)
        for r in records:
            self.add(r)

    def add(self, record: VlmRecord) -> None:
        self.records.append(record)
        self.by_key[record.key] = record
        self.by_step[(record.step, record.role)].append(record)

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
                                "logged_prompt": hit.prompt if hit is not None else None,
                                "answered_by": self.answerer.name if self.answerer else "log"})
            if self.answerer is not None:
                answer = self.answerer.generate(dataclasses.replace(request, cache_key=key))
                return dataclasses.replace(answer, key=key)
        text = hit.answer if hit is not None else ""
        return VlmResponse(text=text, source="cache", model=request.model, key=key)


@dataclass
class Rebuilt:
    config: Config
    task: Task
    seed: int
    model: str
    embedder: LoggedEmbedder | None
    vlm_records: list[VlmRecord]
    labels: dict[int, str] | None = None  # the detector's classes (sim logs: from the house)
    rebuilds: dict[Any, Any] = dataclasses.field(default_factory=dict)  # step -> logged tree


def rebuild(log: EpisodeLog, overrides: Iterable[str] = ()) -> Rebuilt:
    rb = _setup(log, overrides)
    take = _taker(rb)
    for m in log.messages([EMBEDDING, VLM, MEMORY]):  # one pass over the chunks for all
        take(m)
    return rb


def _setup(log: EpisodeLog, overrides: Iterable[str]) -> Rebuilt:
    """The agent's config, task and seeds from the metadata; no records yet."""
    logged = log.logged_config
    if logged is None:
        raise InputError(f"{log.path}: the log holds no agent config, so there is no agent to replay")
    overrides = list(overrides)
    config = apply_overrides(logged, overrides) if overrides else logged  # none: as logged
    task = log.task or Task("")
    seed = log.seeds.episode_seed or 0
    model = log.vlm_model or ""
    name = log.embedder or "logged"
    emb = LoggedEmbedder({}, name) if config.ablation.dorsal_stream else None
    house = log.house  # a malformed spec is an input error naming the log
    try:
        labels = detector_labels(house) if house is not None else None
    except (TypeError, ValueError) as exc:  # an edited or damaged house spec
        raise InputError(f"{log.path}: the metadata's house spec is malformed ({exc}); "
                         "'doraemon doctor' lists what is wrong") from None
    return Rebuilt(config, task, seed, model, emb, [], labels, {})


def _taker(rb: Rebuilt, vlm: Callable[[VlmRecord], None] | None = None
           ) -> Callable[[Message], None]:
    """What takes one ``/doraemon/vlm``, ``/doraemon/embedding`` or ``/doraemon/memory``
    record into ``rb`` (and hands each VLM record to ``vlm`` too)."""
    vectors = rb.embedder.vectors if rb.embedder is not None else {}

    def take(m: Message) -> None:
        rec = m.record
        if m.topic == VLM:
            answer = rec if isinstance(rec, VlmRecord) else VlmRecord.from_json(m.data)
            rb.vlm_records.append(answer)
            if vlm is not None:
                vlm(answer)
        elif isinstance(rec, MemoryRecord):
            if rec.kind == "rebuild" and rec.tree is not None:
                rb.rebuilds[rec.step] = rec.tree.to_json()
        elif isinstance(rec, EmbeddingRecord) and rec.text is not None:
            vectors[rec.text] = rec.vector()
            if rb.embedder is not None and not rb.embedder.dim:
                rb.embedder.dim = vectors[rec.text].size

    return take


def prehashed_frames(bundles: Iterable[tuple[StepRecord, dict[str, Any]]]
                     ) -> Iterator[tuple[StepRecord, Observation]]:
    """``(step, observation)`` of each bundle (:meth:`EpisodeLog.bundles`), decoded on the
    prefetch threads, which also hash each RGB frame for the VLM cache keys (SHA-256, like
    PNG decoding, releases the GIL, so both overlap the agent's step). Each frame's hash is
    handed to :data:`FRAME_HASHES` here, in order, as the frame is handed on: the keys are
    those the agent would compute itself, from the same pixels."""
    from doraemon_replay.runtime.executor import prefetch

    def decode(b: tuple[StepRecord, dict[str, Any]]) -> tuple[StepRecord, Observation, Prehashed]:
        obs = observation_from(*b)
        return b[0], obs, prehash(obs.rgb)

    # One decoding thread: a frame's decoding and hashing take less than the agent's step,
    # and a second thread only contended with the agent and the reader for two cores
    # (replay 2-10 % faster with one in three same-process interleaved runs over 100 logs).
    for step, obs, pre in prefetch(decode, iter(bundles), threads=1):
        FRAME_HASHES.put(pre, obs.step)
        yield step, obs


class StreamedReplay:
    """Strict replay's single pass over a log: the frames, and the records that answer
    them (VLM answers, embeddings, logged hierarchy trees) taken in as the pass meets
    them, so no chunk is read and decompressed twice.

    The recorder writes a step's records before its step record, so each lookup finds
    its record already read. A lookup that finds nothing reads the whole file's records
    first (:meth:`finish`), so it is a miss only if the log has no such record; and
    :meth:`consistent` checks, after the pass, that every answer, embedding and tree
    used is the one the whole file holds (a log written in another order, or with a
    key twice, is then replayed the two-pass way).
    """

    def __init__(self, log: EpisodeLog, overrides: Iterable[str] = ()) -> None:
        self.log = log
        self.rb = _setup(log, overrides)
        self.complete = False
        self.served: dict[str, VlmRecord] = {}
        self.trees: dict[Any, Any] = {}  # step -> the logged tree it was compared with
        self.cache = _StreamedCache(self)
        self.standin = WhatIfVlm(())
        self._take = _taker(self.rb, self._vlm)
        if self.rb.embedder is not None:
            self.rb.embedder.before_miss = self.finish
            self.rb.embedder.served = {}

    def _vlm(self, record: VlmRecord) -> None:
        self.cache.add(record)
        self.standin.add(record)

    def agent(self) -> tuple[Agent, WhatIfVlm]:
        """The agent answered from this log (as :func:`replay_agent`)."""
        vlm = CachedVlm(self.standin, self.cache, mode="fallback")
        if self.rb.embedder is not None:
            self.rb.embedder.stand_in = True
        return Agent(self.rb.config, vlm, self.rb.embedder, model=self.rb.model), self.standin

    def frames(self) -> Iterator[tuple[StepRecord, Observation]]:
        """``log.frames(segmentation=False)``, taking in the records on the way."""

        def take(m: Message) -> None:
            if not self.complete:
                self._take(m)

        def bundles() -> Iterator[tuple[StepRecord, dict[str, Any]]]:
            for b in step_bundles(self.log, [RGB, DEPTH, CALIBRATION, EMBEDDING, VLM, MEMORY],
                                  each=take):
                if RGB in b.messages and DEPTH in b.messages:
                    yield b.step, b.images()
            self.complete = True  # the pass met every record

        yield from prehashed_frames(bundles())

    def tree(self, step: Any, replayed: Any) -> Any:
        """The logged hierarchy of ``step`` (noted, for :meth:`consistent`)."""
        logged = self.rb.rebuilds.get(step)
        if logged is None and replayed is not None:
            self.finish()
            logged = self.rb.rebuilds.get(step)
        self.trees[step] = logged
        return logged

    def finish(self) -> bool:
        """Take in every record of the file (one more pass), replacing what was taken."""
        if self.complete:
            return False
        self.complete = True
        rb = self.rb
        rb.vlm_records.clear()
        rb.rebuilds.clear()
        if rb.embedder is not None:
            rb.embedder.vectors.clear()
        ResponseCache.__init__(self.cache)
        self.standin.load(())
        take = _taker(rb, self._vlm)
        for m in self.log.messages([EMBEDDING, VLM, MEMORY]):
            take(m)
        return True

    def consistent(self) -> bool:
        """Whether everything this pass served is what the whole file holds."""
        self.finish()  # a no-op after a pass that met the end of the file
        rb = self.rb
        if any(rb.rebuilds.get(step) != tree for step, tree in self.trees.items()):
            return False
        if any(ResponseCache.get(self.cache, k) != r for k, r in self.served.items()):
            return False
        if rb.embedder is None or not rb.embedder.served:
            return True
        vectors = rb.embedder.vectors
        return all(t in vectors and vectors[t].dtype == v.dtype and np.array_equal(vectors[t], v)
                   for t, v in rb.embedder.served.items())


class _StreamedCache(ResponseCache):
    """The response cache of a :class:`StreamedReplay`: a key not read yet reads the rest
    of the file before it counts as a miss; every answer served is noted."""

    def __init__(self, stream: StreamedReplay) -> None:
        super().__init__()
        self._stream = stream

    def get(self, key: str) -> VlmRecord | None:
        hit = super().get(key)
        if hit is None and self._stream.finish():
            hit = super().get(key)
        if hit is not None:
            self._stream.served[key] = hit
        return hit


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
