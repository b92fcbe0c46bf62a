"""Recording simulated episodes to MCAP, one job per episode (what ``doraemon record`` runs).

A job is plain data, so it runs the same in this process or in a worker; each
process keeps its compiled houses, environments and the embedder between
jobs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config, standin_label
from doraemon_replay.embedders import TextEmbedder, make_embedder
from doraemon_replay.outputs import Holder, claim, partial_path
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.sim.houses import open_house
from doraemon_replay.vlm.backends import make_backend
from doraemon_replay.vlm.cache import Budget, CachedVlm
from doraemon_replay.world.episodes import make_episode
from doraemon_replay.world.parts import detector_labels
from recorders.mcap_recorder import McapRecorder, log_name
from recorders.runner import run_episode


@dataclass(frozen=True)
class EpisodeJob:
    """What every recording job names: the episode, where its log goes, the agent's config
    and the VLM and embedder that serve it."""

    house_seed: int
    index: int
    out_dir: str
    config: dict[str, Any]
    vlm: str = "standin"
    vlm_model: str | None = None
    vlm_base_url: str | None = None
    cache_mode: str = "record"
    embedder: str = "minilm"
    overwrite: bool = False


@dataclass(frozen=True)
class RecordJob(EpisodeJob):
    """An ObjectNav episode."""

    timing: bool = False


_ENVS: dict[tuple[int, str], NavEnv] = {}
_EMBEDDERS: dict[str, TextEmbedder] = {}


def _env(house_seed: int, config: Config) -> NavEnv:
    key = (house_seed, config.to_json())
    if key not in _ENVS:
        _ENVS[key] = NavEnv(open_house(config, house_seed=house_seed), config)
    return _ENVS[key]


def embedder(name: str) -> TextEmbedder:
    if name not in _EMBEDDERS:
        _EMBEDDERS[name] = make_embedder(name)
    return _EMBEDDERS[name]


def planned_path(job: RecordJob) -> Path:
    config = Config.from_dict(job.config)
    env = _env(job.house_seed, config)
    return Path(job.out_dir) / log_name(make_episode(env.world, job.index), config)


def backend_label(config: Config) -> str:
    """The ``vlm_backend`` of the metadata and the eval table: ``standin:<profile>`` for the
    stand-in, else the backend's name."""
    backend = "standin" if config.vlm.backend == "oracle" else config.vlm.backend
    return f"standin:{standin_label(config.vlm)}" if backend == "standin" else backend


def record_episode(job: RecordJob) -> dict[str, Any]:
    """Record one episode; a summary dict (``skipped`` set when the log exists or another
    live run is recording it). A failure raises its :class:`DoraemonError` (an executor
    carries it back from a worker with :func:`~doraemon_replay.executor.each`).

    The episode is claimed first (an exclusive ``NAME.mcap.claim``), so concurrent
    runs into one folder each record their own episodes; the log is written as
    ``NAME.mcap.partial`` and renamed when finished, so a failed run leaves no
    ``NAME.mcap`` and a re-run records the episode again.
    """
    target = planned_path(job)
    got = claim(target)
    if isinstance(got, Holder):
        return {"index": job.index, "skipped": f"{target}: being recorded by {got.describe()}"}
    try:
        if target.exists() and not job.overwrite:
            return {"index": job.index,
                    "skipped": f"{target}: it exists (pass --force to overwrite it)"}
        # A run that died left this unfinished write; the episode is recorded again from scratch.
        partial_path(target).unlink(missing_ok=True)
        return _record_claimed(job)
    finally:
        got.release()


R = TypeVar("R", bound=McapRecorder)


def recorder_and_agent(job: EpisodeJob, config: Config, env: NavEnv, kind: type[R], *,
                       timing: bool = False) -> tuple[R, Agent]:
    """The job's recorder (of ``kind``) and the agent it records, answered by the job's VLM
    through the response cache, whose records reach the log as they are answered."""
    backend = make_backend(job.vlm, config.vlm, model=job.vlm_model, base_url=job.vlm_base_url)
    model = str(getattr(backend, "model", "") or job.vlm)
    emb = embedder(job.embedder) if config.ablation.dorsal_stream else None
    recorder = kind(Path(job.out_dir), config=config, house=env.house,
                    vlm_backend=backend_label(config), vlm_model=model,
                    embedder=emb.name if emb else "none", overwrite=job.overwrite, timing=timing)
    vlm = CachedVlm(backend, mode=job.cache_mode, sink=recorder.vlm_sink,  # type: ignore[arg-type]
                    budget=Budget.from_config(config.vlm))
    # Every sim frame carries its perception (what a detector sees); only the stand-in
    # reads it, and it lets a later what-if answer changed requests with the stand-in.
    return recorder, Agent(config, vlm, emb, model=model, labels=detector_labels(env.spec))


def _record_claimed(job: RecordJob) -> dict[str, Any]:
    recorder: McapRecorder | None = None
    try:
        config = Config.from_dict(job.config)
        env = _env(job.house_seed, config)
        recorder, agent = recorder_and_agent(job, config, env, McapRecorder, timing=job.timing)
        result = run_episode(env, agent, job.index, observers=[recorder], keep_records=False)
    except BaseException:
        _abandon(recorder)
        raise
    return {"index": job.index, "house_seed": job.house_seed, "path": str(recorder.path),
            "target": result.episode.task.category,
            "success": result.success, "spl": result.spl, "steps": result.steps,
            "path_length": result.path_length, "stop_reason": result.stop_reason}


def _abandon(recorder: McapRecorder | None) -> None:
    """Leave a failed episode's log as ``NAME.mcap.partial`` (never under its final name)."""
    if recorder is not None and recorder.writer is not None:
        recorder.writer.abandon()
        recorder.writer = None
