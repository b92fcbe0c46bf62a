"""The GOAT runner: one lifelong episode, its subgoals one after another in one house.

The agent keeps its topological map, hierarchy and exploration map across
subgoals (:meth:`Agent.next_subgoal`); the stop of one subgoal (or the end of
its step budget) starts the next from where the body stands, with the step
count and sim time running on. Success is GOAT's: an instance goal (language
or image) succeeds only at a viewpoint of *that* instance with it in view, a
category goal at any instance; SPL's shortest path is the geodesic distance
from the subgoal's own start pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from doraemon_replay.agent.core import Agent
from doraemon_replay.numeric.metrics import spl
from doraemon_replay.numeric.quantize import as_logged
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.types import Observation, Pose
from doraemon_replay.vlm.perception import perceive
from doraemon_replay.world.goals import Goal
from doraemon_replay.world.goat import GoatEpisode
from doraemon_replay.world.parts import detector_labels
from recorders.runner import EpisodeObserver, EpisodeResult, Progress, StepResult, drive


@dataclass(frozen=True)
class GoalImage:
    """An image goal's frame and what a detector sees in it (for the stand-in)."""

    observation: Observation
    perception: dict[str, Any] | None


@dataclass
class SubgoalResult:
    index: int
    goal: Goal
    start_step: int
    end_step: int  # exclusive
    start_pose: Pose
    geodesic_distance: float | None
    path_length: float = 0.0
    success: bool = False
    outcome: str = "max_steps"  # agent_stop, max_steps, episode_budget, vlm_budget, interrupted
    found_object: int | None = None

    @property
    def steps(self) -> int:
        return self.end_step - self.start_step

    @property
    def spl(self) -> float | None:
        return spl(self.success, self.geodesic_distance, self.path_length)

    def to_dict(self) -> dict[str, Any]:
        """The ``/doraemon/subgoal`` record."""
        return {"index": self.index, "kind": self.goal.kind, "goal": self.goal.text,
                "category": self.goal.category, "object_ids": list(self.goal.object_ids),
                "start_step": self.start_step, "end_step": self.end_step, "steps": self.steps,
                "start_pose": self.start_pose.to_dict(),
                "geodesic_distance": self.geodesic_distance, "path_length": self.path_length,
                "outcome": self.outcome, "success": self.success, "spl": self.spl,
                "found_object": self.found_object}


@dataclass
class GoatResult:
    goat: GoatEpisode
    subgoals: list[SubgoalResult]
    steps: int
    path_length: float
    stop_reason: str
    final_pose: dict[str, float]
    records: list[StepResult] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return float(np.mean([s.success for s in self.subgoals])) if self.subgoals else 0.0

    @property
    def mean_spl(self) -> float:
        return float(np.mean([s.spl or 0.0 for s in self.subgoals])) if self.subgoals else 0.0

    def episode_result(self) -> EpisodeResult:
        """The ObjectNav-shaped result of the whole episode (the ``/doraemon/episode`` record):
        success: every subgoal succeeded; SPL: the mean over subgoals."""
        first = self.goat.subgoal_episode(0, self.goat.start, self.goat.geodesic_distance)
        return EpisodeResult(episode=first, success=bool(self.subgoals) and all(
                                 s.success for s in self.subgoals), spl=self.mean_spl,
                             path_length=self.path_length, steps=self.steps,
                             stop_reason=self.stop_reason, final_pose=self.final_pose,
                             found_object=None, records=self.records)


class GoatObserver(EpisodeObserver):
    """The extra hooks of a GOAT episode; every one is optional."""

    def on_goat_start(self, goat: GoatEpisode, images: dict[int, GoalImage]) -> None:
        """Before ``on_start``: the subgoal sequence and the rendered goal images by index."""

    def on_subgoal_start(self, index: int, goal: Goal, t_ns: int) -> None:
        """A subgoal begins at the frame of sim time ``t_ns``."""

    def on_subgoal_end(self, result: SubgoalResult) -> None:
        """A subgoal is over."""

    def on_goat_end(self, result: GoatResult) -> None:
        """The episode is over; ``on_end`` follows."""


def goal_images(env: NavEnv, goat: GoatEpisode) -> dict[int, GoalImage]:
    """Render every image goal of the episode (from its view pose), with its perception."""
    labels = detector_labels(env.spec)
    out: dict[int, GoalImage] = {}
    for k, goal in enumerate(goat.subgoals):
        if goal.kind == "image" and goal.view is not None:
            obs = as_logged(env.render_view(goal.view))
            out[k] = GoalImage(obs, perceive(obs.rgb, obs.depth, obs.segmentation, labels))
    return out


def run_goat_episode(env: NavEnv, agent: Agent, goat: GoatEpisode, *,
                     observers: Sequence[EpisodeObserver] = (),
                     keep_records: bool = True) -> GoatResult:
    """Run a lifelong episode to its end: every subgoal, or until the episode's budget ends."""
    cfg = agent.config.goat
    images = goal_images(env, goat)
    first = goat.subgoal_episode(0, goat.start, goat.geodesic_distance)
    obs, _ = env.reset(options={"episode": first})
    for o in observers:
        if isinstance(o, GoatObserver):
            o.on_goat_start(goat, images)
        o.on_start(first)
    results: list[SubgoalResult] = []
    done = Progress()
    stop_reason = "completed"
    budget_spent = False
    try:
        for k, goal in enumerate(goat.subgoals):
            here = env.pose
            geo = goat.geodesic_distance if k == 0 else \
                env.world.distance_to_objects(here.x, here.y, goal.object_ids)[0]
            sub = SubgoalResult(k, goal, done.steps, done.steps, here,
                                geo if np.isfinite(geo) else None)
            results.append(sub)
            if budget_spent or done.steps >= cfg.max_steps:
                sub.outcome = "vlm_budget" if budget_spent else "episode_budget"
                _notify_end(observers, sub)
                continue
            if k > 0:
                obs, _ = env.continue_with(goat.subgoal_episode(k, here, sub.geodesic_distance
                                                                or 0.0))
            env.step_limit = min(done.steps + cfg.max_steps_per_subgoal, cfg.max_steps)
            image = images.get(k)
            kwargs = {"goal_image": image.observation.rgb if image else None,
                      "goal_perception": image.perception if image else None}
            if k == 0:
                agent.reset(goal.task(), seed=goat.seed, **kwargs)  # type: ignore[arg-type]
            else:
                agent.next_subgoal(goal.task(), **kwargs)  # type: ignore[arg-type]
            for o in observers:
                if isinstance(o, GoatObserver):
                    o.on_subgoal_start(k, goal, obs.t_ns)
            done.new_leg()
            try:
                sub.outcome, obs, last = drive(env, agent, obs, goal.task(), observers, done,
                                               keep_records=keep_records)
            finally:
                sub.path_length, sub.end_step = done.leg_path, done.steps
            if sub.outcome == "vlm_budget":
                budget_spent = True
                stop_reason = "vlm_budget"
            elif sub.outcome == "agent_stop" and last is not None:
                sub.success, sub.found_object = bool(last["success"]), last["found_object"]
            _notify_end(observers, sub)
    except KeyboardInterrupt:
        if results and results[-1].outcome not in ("agent_stop",):
            results[-1].outcome = "interrupted"
        _finish(observers, GoatResult(goat, results, done.steps, done.path, "interrupted",
                                      env.pose.to_dict(), done.records))
        raise
    finally:
        env.step_limit = None
    if not budget_spent and done.steps >= cfg.max_steps and any(
            r.outcome == "episode_budget" for r in results):
        stop_reason = "episode_budget"
    result = GoatResult(goat, results, done.steps, done.path, stop_reason, env.pose.to_dict(),
                        done.records)
    _finish(observers, result)
    return result


def _notify_end(observers: Sequence[EpisodeObserver], sub: SubgoalResult) -> None:
    for o in observers:
        if isinstance(o, GoatObserver):
            o.on_subgoal_end(sub)


def _finish(observers: Sequence[EpisodeObserver], result: GoatResult) -> None:
    ep = result.episode_result()
    for o in observers:
        if isinstance(o, GoatObserver):
            o.on_goat_end(result)
        o.on_end(ep)
