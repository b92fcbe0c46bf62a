"""The GOAT task kind: lifelong episodes to MCAP (what ``doraemon record --task goat`` runs).

Its episodes are :func:`~doraemon_replay.world.goat.make_goat_episode`'s, run by
:func:`~recorders.goat_runner.run_goat_episode` and written by :class:`GoatRecorder`;
the job, the claim and the summary are every task kind's
(:mod:`recorders.task`, :mod:`recorders.sim_record`).

A GOAT log is an ObjectNav log plus: the subgoal sequence in the metadata
(``task_kind`` = ``goat``, ``tasks``: each goal with its image goal's
perception), a ``/doraemon/subgoal`` record per subgoal, the goal images on
``/doraemon/subgoal/image`` (at the start of their subgoal) and the subgoal
index in every step record. Files are named ``house<S>_goat<NNN>_seed<seed>``
so they never collide with ObjectNav logs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config
from doraemon_replay.log.records import EpisodeRecord, GoatTask, Metadata, SubgoalRecord
from doraemon_replay.log.schema import SUBGOAL_IMAGE
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.world.episodes import Episode
from doraemon_replay.world.goals import Goal
from doraemon_replay.world.goat import GoatEpisode, make_goat_episode
from doraemon_replay.world.navworld import NavWorld
from recorders.goat_runner import GoalImage, GoatObserver, GoatResult, SubgoalResult, run_goat_episode
from recorders.mcap_recorder import McapRecorder, cfg_suffix, episode_record
from recorders.runner import EpisodeResult
from recorders.task import RecordJob, RecordSummary, SubgoalSummary


def goat_log_name(goat: GoatEpisode, config: Config | None = None) -> str:
    """``house<S>_goat<NNN>_seed<seed>.mcap`` (``_cfg<digest>`` as for ObjectNav logs)."""
    return f"house{goat.house_seed}_goat{goat.index:03d}_seed{goat.seed}{cfg_suffix(config)}.mcap"


def tasks_metadata(goat: GoatEpisode, images: dict[int, GoalImage]) -> list[dict[str, Any]]:
    """The metadata's ``tasks``: each subgoal's goal, its task text and, for an image goal,
    what a detector sees in the goal image (a what-if's stand-in reads it)."""
    out = []
    for k, goal in enumerate(goat.subgoals):
        image = images.get(k)
        out.append(GoatTask.of(k, goal, perception=image.perception if image else None).to_json())
    return out


class GoatRecorder(McapRecorder, GoatObserver):
    """Writes ``<out>/<goat_log_name>.mcap`` for a GOAT episode."""

    goat: GoatEpisode | None = None

    def on_goat_start(self, goat: GoatEpisode, images: dict[int, GoalImage]) -> None:
        self.goat = goat
        self.images = images
        self.result: GoatResult | None = None

    def log_path(self, episode: Episode) -> Path:
        assert self.goat is not None, "on_goat_start comes first"
        return self.out_dir / goat_log_name(self.goat, self.config)

    def metadata(self, episode: Episode) -> Metadata:
        assert self.goat is not None, "on_goat_start comes first"
        return super().metadata(episode).with_(
            episode=self.goat.to_dict(), task_kind="goat",
            tasks=tasks_metadata(self.goat, self.images))

    def opening(self, episode: Episode) -> tuple[set[int], str]:
        goat = self.goat
        assert goat is not None
        texts = "; ".join(f"{k}: {g.kind} {g.text}" for k, g in enumerate(goat.subgoals))
        return ({i for g in goat.subgoals for i in g.object_ids},
                f"GOAT episode {goat.index} of house {goat.house_seed}: {len(goat.subgoals)} "
                f"subgoals ({texts}) (vlm {self.vlm_backend})")

    def on_subgoal_start(self, index: int, goal: Goal, t_ns: int) -> None:
        assert self.writer is not None
        self.subgoal = index
        self.writer.log(t_ns, f"subgoal {index} ({goal.kind}): find {goal.text}")
        if index in self.images:
            self.writer.image(SUBGOAL_IMAGE, t_ns, self.images[index].observation.rgb)

    def on_subgoal_end(self, result: SubgoalResult) -> None:
        assert self.writer is not None
        self.writer.record(self._t_ns, SubgoalRecord.from_json(result.to_dict()))
        self.writer.end_step()

    def on_goat_end(self, result: GoatResult) -> None:
        self.result = result

    def episode_record(self, result: EpisodeResult) -> EpisodeRecord:
        goat = self.result
        subs = goat.subgoals if goat else []
        return episode_record(result).replace(
            success=None, spl=goat.mean_spl if goat else None,
            subgoal_success_rate=goat.success_rate if goat else None, subgoals=len(subs),
            subgoals_succeeded=sum(s.success for s in subs), target=None, task_kind="goat",
            found_object=None)


class Goat:
    """The :class:`~recorders.task.TaskKind` of GOAT lifelong episodes."""

    name = "goat"
    recorder = GoatRecorder

    def episode(self, world: NavWorld, job: RecordJob, config: Config) -> GoatEpisode:
        subgoals = job.subgoals if job.subgoals is not None else config.goat.subgoals
        return make_goat_episode(world, job.index, subgoals)

    def log_name(self, episode: GoatEpisode, config: Config) -> str:
        return goat_log_name(episode, config)

    def run(self, env: NavEnv, agent: Agent, episode: GoatEpisode,
            recorder: McapRecorder) -> RecordSummary:
        result = run_goat_episode(env, agent, episode, observers=[recorder], keep_records=False)
        whole = result.episode_result()
        return RecordSummary(
            task_kind=self.name, house_seed=episode.house_seed, index=episode.index,
            path=str(recorder.path), target=None, success=whole.success, spl=result.mean_spl,
            steps=result.steps, path_length=result.path_length, stop_reason=result.stop_reason,
            success_rate=result.success_rate, subgoals=tuple(
                SubgoalSummary(index=s.index, kind=s.goal.kind, goal=s.goal.text,
                               success=s.success, spl=s.spl, steps=s.steps, outcome=s.outcome)
                for s in result.subgoals))


GOAT = Goat()
