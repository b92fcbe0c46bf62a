"""A log read step by step for the view: each step record with what was written beside it.

Images are decoded by the log reader (``observation_from``: the pixels the
agent saw, whatever the format version stores), a few steps ahead on threads.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from doraemon_replay.log import bundles
from doraemon_replay.log import schema as topics
from doraemon_replay.log.reader import EpisodeLog, intrinsics_from, observation_from
from doraemon_replay.log.records import MemoryRecord, StepRecord, VlmRecord
from doraemon_replay.types import Observation

IMAGE_TOPICS = (topics.RGB, topics.DEPTH, topics.SEGMENTATION, topics.CALIBRATION)
TOPICS = (*IMAGE_TOPICS, topics.VLM, topics.MEMORY)


@dataclass
class StepBundle:
    """One step: its record, the VLM and memory records and the raw image messages before it."""

    record: StepRecord
    vlm: list[VlmRecord] = field(default_factory=list)
    memory: list[MemoryRecord] = field(default_factory=list)
    images: dict[str, Any] = field(default_factory=dict)
    observation: Observation | None = None  # decoded when the step has RGB and depth

    @property
    def step(self) -> int:
        return int(self.record.step)

    @property
    def t_ns(self) -> int:
        return int(self.record.t_ns)

    def intrinsics(self) -> np.ndarray | None:
        cal = self.images.get(topics.CALIBRATION)
        return None if cal is None else intrinsics_from(cal).matrix()


def _raw(log: EpisodeLog) -> Iterator[StepBundle]:
    for b in bundles.step_bundles(log, TOPICS):
        yield StepBundle(b.step, b.vlm, b.memory, b.images())


def _decode(bundle: StepBundle) -> StepBundle:
    if topics.RGB in bundle.images and topics.DEPTH in bundle.images:
        bundle.observation = observation_from(bundle.record, bundle.images)
    return bundle


def step_bundles(log: EpisodeLog) -> Iterator[StepBundle]:
    """Every step of ``log`` in order, images decoded a few steps ahead."""
    from doraemon_replay.runtime.executor import prefetch

    yield from prefetch(_decode, _raw(log))
