"""One step stream: each step record with what was written before it, as the caller asks.

The recorder writes a step's frames, VLM requests, memory records and embeddings
before its step record; :func:`step_bundles` reads the topics a caller names in
one pass and hands each step record (typed) on with them, so replay, eval, the
viewer and what-if read a log the same way, and a new per-step topic is one
change here.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

from doraemon_replay.log.message import Message
from doraemon_replay.log.records import (
    EmbeddingRecord,
    MemoryRecord,
    StepRecord,
    VlmRecord,
)
from doraemon_replay.log.schema import EMBEDDING, MEMORY, STEP, VLM

RECORD_TOPICS = (VLM, MEMORY, EMBEDDING)


class MessageSource(Protocol):
    """What a step stream reads from (an :class:`~doraemon_replay.log.reader.EpisodeLog`)."""

    def messages(self, topics: Iterable[str] | None = None, *,
                 undecoded: Iterable[str] = ()) -> Iterator[Message]: ...


@dataclass
class StepBundle:
    """One step: its record and, of the topics asked for, what was written before it."""

    step: StepRecord
    vlm: list[VlmRecord] = field(default_factory=list)
    memory: list[MemoryRecord] = field(default_factory=list)
    embeddings: list[EmbeddingRecord] = field(default_factory=list)
    messages: dict[str, Message] = field(default_factory=dict)  # other topics: the last one

    def images(self) -> dict[str, Any]:
        """The decoded messages of the other topics by topic (``observation_from`` takes them)."""
        return {topic: m.data for topic, m in self.messages.items()}


def step_bundles(log: MessageSource, topics: Iterable[str], *, undecoded: Iterable[str] = (),
                 each: Callable[[Message], None] | None = None) -> Iterator[StepBundle]:
    """Each step of ``log`` with the messages of ``topics`` written before it, in order.

    ``undecoded``: as :meth:`EpisodeLog.messages` (protobuf messages left as their bytes).
    ``each``: called with every message of the VLM, memory and embedding topics asked for
    as it is read, those after the last step too (what replay takes in as it goes).
    """
    wanted = list(dict.fromkeys([*topics, STEP]))
    vlm: list[VlmRecord] = []
    memory: list[MemoryRecord] = []
    embeddings: list[EmbeddingRecord] = []
    messages: dict[str, Message] = {}
    for m in log.messages(wanted, undecoded=undecoded):
        rec = m.record
        if m.topic == STEP:
            step = rec if isinstance(rec, StepRecord) else StepRecord.from_json(m.data)
            yield StepBundle(step, vlm, memory, embeddings, messages)
            vlm, memory, embeddings, messages = [], [], [], {}
        elif m.topic in RECORD_TOPICS:
            if each is not None:
                each(m)
            if m.topic == VLM:
                vlm.append(rec if isinstance(rec, VlmRecord) else VlmRecord.from_json(m.data))
            elif m.topic == MEMORY:
                memory.append(rec if isinstance(rec, MemoryRecord) else
                              MemoryRecord.from_json(m.data))
            else:
                embeddings.append(rec if isinstance(rec, EmbeddingRecord) else
                                  EmbeddingRecord.from_json(m.data))
        else:
            messages[m.topic] = m
