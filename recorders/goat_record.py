"""Recording GOAT lifelong episodes to MCAP (what ``doraemon record --task goat`` runs).

A GOAT log is an ObjectNav log plus: the subgoal sequence in the metadata
(``task_kind`` = ``goat``, ``tasks``: each goal with its image goal's
perception), a ``/doraemon/subgoal`` record per subgoal, the goal images on
``/doraemon/subgoal/image`` (at the start of their subgoal) and the subgoal
index in every step record. Files are named ``house<S>_goat<NNN>_seed<seed>``
so they never collide with ObjectNav logs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from doraemon_replay.config import Config
from doraemon_replay.log.records import EpisodeRecord, GoatTask, Metadata, SubgoalRecord
from doraemon_replay.log.schema import SUBGOAL_IMAGE
from doraemon_replay.world.episodes import Episode
from doraemon_replay.world.goals import Goal
from doraemon_replay.world.goat import GoatEpisode, make_goat_episode
from recorders.goat_runner import GoalImage, GoatObserver, GoatResult, SubgoalResult, run_goat_episode
from recorders.mcap_recorder import McapRecorder, cfg_suffix, episode_record
from recorders.runner import EpisodeResult
from recorders.sim_record import EpisodeJob, _env, recorder_and_agent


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


@dataclass(frozen=True)
class GoatJob(EpisodeJob):
    """A GOAT lifelong episode of ``subgoals`` goals."""

    subgoals: int = 6


def goat_episode_of(job: GoatJob) -> GoatEpisode:
    config = Config.from_dict(job.config)
    return make_goat_episode(_env(job.house_seed, config).world, job.index, job.subgoals)


def planned_goat_path(job: GoatJob) -> Path:
    return Path(job.out_dir) / goat_log_name(goat_episode_of(job), Config.from_dict(job.config))


def record_goat_episode(job: GoatJob) -> dict[str, Any]:
    """Record one GOAT episode; a summary dict. A failure raises its :class:`DoraemonError`
    (an executor carries it back from a worker with :func:`~doraemon_replay.executor.each`)."""
    config = Config.from_dict(job.config)
    env = _env(job.house_seed, config)
    goat = make_goat_episode(env.world, job.index, job.subgoals)
    recorder, agent = recorder_and_agent(job, config, env, GoatRecorder)
    result = run_goat_episode(env, agent, goat, observers=[recorder], keep_records=False)
    return {"index": job.index, "house_seed": job.house_seed, "path": str(recorder.path),
            "subgoals": [s.to_dict() for s in result.subgoals], "steps": result.steps,
            "success_rate": result.success_rate, "spl": result.mean_spl,
            "stop_reason": result.stop_reason}


def subgoal_line(sub: dict[str, Any]) -> str:
    spl = "-" if sub["spl"] is None else f"{sub['spl']:.2f}"
    return (f"  subgoal {sub['index']} {sub['kind']:<8} {sub['goal'][:40]:<40} "
            f"success={sub['success']!s:<5} spl={spl} steps={sub['steps']:>3} {sub['outcome']}")
