"""The sim episode runner: environment + agent, one episode at a time.

The runner hands the agent each frame exactly as a log stores it
(:func:`doraemon_replay.numeric.quantize.as_logged`), executes the decision, and
reports every step to the observers it was given (the MCAP recorder is one),
so recording wraps the loop instead of living inside the sim or the agent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from doraemon_replay.agent.core import Agent
from doraemon_replay.numeric.metrics import spl
from doraemon_replay.numeric.quantize import as_logged
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.types import Decision, Observation, Task
from doraemon_replay.vlm.cache import BudgetExhausted
from doraemon_replay.world.episodes import Episode


@dataclass
class StepResult:
    """One simulated step as the runner took it (the observation, the decision, what the world
    did); the log's record of it is :class:`doraemon_replay.log.records.StepRecord`."""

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
    records: list[StepResult] = field(default_factory=list)


class EpisodeObserver:
    """Hooks a recorder implements; every one is optional."""

    def on_start(self, episode: Episode) -> None:
        """Before the first observation."""

    def on_observation(self, obs: Observation) -> None:
        """A frame, before the agent decides on it."""

    def on_step(self, record: StepResult) -> None:
        """The decision and what the world did with it."""

    def on_end(self, result: EpisodeResult) -> None:
        """The episode is over (also after an interrupt, with stop_reason "interrupted")."""


@dataclass
class Progress:
    """What an episode has done so far; ``leg_*`` count since the caller last reset them
    (a GOAT subgoal)."""

    steps: int = 0
    path: float = 0.0
    leg_steps: int = 0
    leg_path: float = 0.0
    records: list[StepResult] = field(default_factory=list)

    def new_leg(self) -> None:
        self.leg_steps, self.leg_path = 0, 0.0


def drive(env: NavEnv, agent: Agent, obs: Observation, task: Task,
          observers: Sequence[EpisodeObserver], progress: Progress, *,
          keep_records: bool) -> tuple[str, Observation, dict[str, Any] | None]:
    """Step the agent on ``task`` until it stops (``agent_stop``, with the last step's info),
    the env's step limit ends it (``max_steps``) or the VLM budget does (``vlm_budget``)."""
    while True:
        seen = as_logged(obs)
        for observer in observers:
            observer.on_observation(seen)
        try:
            decision = agent.step(seen, task)
        except BudgetExhausted:
            return "vlm_budget", obs, None
        if decision.action is None:  # only a perception-only pass decides no action
            raise RuntimeError(f"step {decision.step}: the agent decided no action to take")
        obs, _, terminated, truncated, info = env.step(decision.action)
        progress.steps += 1
        progress.leg_steps += 1
        progress.path += info["moved"]
        progress.leg_path += info["moved"]
        record = StepResult(seen, decision, info)
        for observer in observers:
            observer.on_step(record)
        if keep_records:
            progress.records.append(record)
        if terminated:
            return "agent_stop", obs, info
        if truncated:
            return "max_steps", obs, info


def run_episode(env: NavEnv, agent: Agent, index: int, *,
                observers: Sequence[EpisodeObserver] = (),
                keep_records: bool = True, episode: Episode | None = None) -> EpisodeResult:
    """Run episode ``index`` of the env's house (or the given ``episode``) to its end."""
    obs, info = env.reset(seed=index, options={"episode": episode} if episode else None)
    episode = info["episode"]
    assert episode is not None
    for observer in observers:
        observer.on_start(episode)
    agent.reset(episode.task, seed=episode.seed)
    done = Progress()
    success, found = False, None
    try:
        stop_reason, _, last = drive(env, agent, obs, episode.task, observers, done,
                                     keep_records=keep_records)
    except KeyboardInterrupt:
        result = _result(episode, False, done, "interrupted", env, None)
        for observer in observers:
            observer.on_end(result)
        raise
    if stop_reason == "agent_stop" and last is not None:
        success, found = bool(last["success"]), last["found_object"]
    result = _result(episode, success, done, stop_reason, env, found)
    for observer in observers:
        observer.on_end(result)
    return result


def _result(episode: Episode, success: bool, done: Progress, stop_reason: str,
            env: NavEnv, found: int | None) -> EpisodeResult:
    return EpisodeResult(episode=episode, success=success,
                         spl=spl(success, episode.geodesic_distance, done.path),
                         path_length=done.path, steps=done.steps, stop_reason=stop_reason,
                         final_pose=env.pose.to_dict(), found_object=found,
                         records=done.records)
