"""Driving a replayed agent through a GOAT log's subgoals (an ObjectNav log has one).

The subgoal sequence comes from the metadata's ``tasks``, the goal images from
``/doraemon/subgoal/image`` (in the order of the image subgoals), and each
step record says its subgoal, so the agent switches at exactly the step the
recorder did, crashed logs included.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from doraemon_replay.agent.core import Agent
from doraemon_replay.log.codecs import image_pixels
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import GoatTask, StepRecord
from doraemon_replay.log.schema import SUBGOAL_IMAGE
from doraemon_replay.types import Task


@dataclass
class SubgoalDriver:
    """Resets the agent for subgoal 0 and moves it on when a step record's subgoal changes."""

    task: Task
    seed: int
    tasks: list[GoatTask] = field(default_factory=list)
    images: dict[int, np.ndarray] = field(default_factory=dict)
    current: int = 0

    @classmethod
    def of(cls, log: EpisodeLog, task: Task, seed: int) -> SubgoalDriver:
        tasks = log.goat_tasks if log.is_goat else []
        images: dict[int, np.ndarray] = {}
        if tasks:
            wanted = [k for k, t in enumerate(tasks) if t.kind == "image"]
            frames = [image_pixels(m.data, rgb=True) for m in log.messages([SUBGOAL_IMAGE])]
            images = dict(zip(wanted, frames, strict=False))
        return cls(task, seed, tasks, images)

    def _goal(self, k: int) -> tuple[Task, dict[str, Any]]:
        t = self.tasks[k]
        return t.agent_task(), {"goal_image": self.images.get(k),
                                "goal_perception": t.goal_perception}

    def reset(self, agent: Agent) -> None:
        if not self.tasks:
            agent.reset(self.task, seed=self.seed)
            return
        self.task, kwargs = self._goal(0)
        agent.reset(self.task, seed=self.seed, **kwargs)
        self.current = 0

    def task_for(self, agent: Agent, step: StepRecord) -> Task:
        """The task of this step record, switching the agent to a new subgoal when it starts."""
        if not self.tasks:
            return self.task
        k = int(step.subgoal if step.subgoal is not None else self.current)
        while self.current < k and self.current + 1 < len(self.tasks):
            self.current += 1
            self.task, kwargs = self._goal(self.current)
            agent.next_subgoal(self.task, **kwargs)
        return self.task
