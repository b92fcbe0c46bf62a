"""The sim episode runner: environment + agent, one episode at a time.

The runner hands the agent each frame exactly as a log stores it
(:func:`doraemon_replay.quantize.as_logged`), executes the decision, and
reports every step to the observers it was given (the MCAP recorder is one),
so recording wraps the loop instead of living inside the sim or the agent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from doraemon_replay.agent.core import Agent
from doraemon_replay.agent.decision import Decision
from doraemon_replay.metrics import spl
from doraemon_replay.quantize import as_logged
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.types import Observation
from doraemon_replay.vlm.cache import BudgetExhausted
from doraemon_replay.world.episodes import Episode


@dataclass
class StepRecord:
    observation: Observation
    decision: Decision
    info: dict[str, Any]


@dataclass
class EpisodeResult:
    episode: Episode
    success: bool
    spl: float | None
    path_length: float
    steps: int
    stop_reason: str
    final_pose: dict[str, float]
    found_object: int | None
    records: list[StepRecord] = field(default_factory=list)


class EpisodeObserver:
    """Hooks a recorder implements; every one is optional."""

    def on_start(self, episode: Episode) -> None:
        """Before the first observation."""

    def on_observation(self, obs: Observation) -> None:
        """A frame, before the agent decides on it."""

    def on_step(self, record: StepRecord) -> None:
        """The decision and what the world did with it."""

    def on_end(self, result: EpisodeResult) -> None:
        """The episode is over (also after an interrupt, with stop_reason "interrupted")."""


def run_episode(env: NavEnv, agent: Agent, index: int, *,
                observers: Sequence[EpisodeObserver] = (),
                keep_records: bool = True, episode: Episode | None = None) -> EpisodeResult:
    """Run episode ``index`` of the env's house (or the given ``episode``) to its end."""
    obs, info = env.reset(seed=index, options={"episode": episode} if episode else None)
    episode: Episode = info["episode"]
    for observer in observers:
        observer.on_start(episode)
    agent.reset(episode.task, seed=episode.seed)
    path = 0.0
    records: list[StepRecord] = []
    stop_reason = "max_steps"
    success, found = False, None
    steps = 0
    try:
        while True:
            seen = as_logged(obs)
            for observer in observers:
                observer.on_observation(seen)
            try:
                decision = agent.step(seen, episode.task)
            except BudgetExhausted:
                stop_reason = "vlm_budget"
                break
            obs, _, terminated, truncated, info = env.step(decision.action)
            steps += 1
            path += info["moved"]
            record = StepRecord(seen, decision, info)
            for observer in observers:
                observer.on_step(record)
            if keep_records:
                records.append(record)
            if terminated:
                stop_reason = "agent_stop"
                success, found = bool(info["success"]), info["found_object"]
                break
            if truncated:
                break
    except KeyboardInterrupt:
        result = _result(episode, False, path, steps, "interrupted", env, None, records)
        for observer in observers:
            observer.on_end(result)
        raise
    result = _result(episode, success, path, steps, stop_reason, env, found, records)
    for observer in observers:
        observer.on_end(result)
    return result


def _result(episode: Episode, success: bool, path: float, steps: int, stop_reason: str,
            env: NavEnv, found: int | None, records: list[StepRecord]) -> EpisodeResult:
    return EpisodeResult(episode=episode, success=success,
                         spl=spl(success, episode.geodesic_distance, path), path_length=path,
                         steps=steps, stop_reason=stop_reason, final_pose=env.pose.to_dict(),
                         found_object=found, records=records)
