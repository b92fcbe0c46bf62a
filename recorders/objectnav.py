"""The ObjectNav task kind: one episode, one target category, one stop.

Its episodes are :func:`~doraemon_replay.world.episodes.make_episode`'s, its
logs are named ``house<S>_ep<NNN>_seed<seed>`` and written by the plain
:class:`~recorders.mcap_recorder.McapRecorder`, and it runs through
:func:`~recorders.runner.run_episode`.
"""

from __future__ import annotations

from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.world.episodes import Episode, make_episode
from doraemon_replay.world.navworld import NavWorld
from recorders.mcap_recorder import McapRecorder, log_name
from recorders.runner import run_episode
from recorders.task import RecordJob, RecordSummary


class ObjectNav:
    """The :class:`~recorders.task.TaskKind` of ObjectNav episodes."""

    name = "objectnav"
    recorder = McapRecorder

    def episode(self, world: NavWorld, job: RecordJob, config: Config) -> Episode:
        return make_episode(world, job.index)

    def log_name(self, episode: Episode, config: Config) -> str:
        return log_name(episode, config)

    def run(self, env: NavEnv, agent: Agent, episode: Episode,
            recorder: McapRecorder) -> RecordSummary:
        result = run_episode(env, agent, episode.index, observers=[recorder], keep_records=False,
                             episode=episode)
        return RecordSummary(
            task_kind=self.name, house_seed=episode.house_seed, index=episode.index,
            path=str(recorder.path), target=result.episode.task.category, success=result.success,
            spl=result.spl, steps=result.steps, path_length=result.path_length,
            stop_reason=result.stop_reason)


OBJECTNAV = ObjectNav()
