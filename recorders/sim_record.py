"""Recording simulated episodes to MCAP, one job per episode (what ``doraemon record`` runs).

One lifecycle for every task kind (:data:`TASK_KINDS`): the job claims its
log, clears what a dead run left, runs the kind's episode with the kind's
recorder and abandons the writer when anything fails. A job is plain data,
so it runs the same in this process or in a worker; each process keeps its
compiled houses, environments and the embedder between jobs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config, standin_label
from doraemon_replay.errors import InputError, UsageError
from doraemon_replay.files.outputs import Holder, claim, make_folder, partial_path
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.sim.houses import open_house
from doraemon_replay.vlm.backends import make_backend
from doraemon_replay.vlm.cache import Budget, CachedVlm
from doraemon_replay.vlm.embedders import TextEmbedder, make_embedder
from doraemon_replay.world.parts import detector_labels
from recorders.goat_record import GOAT
from recorders.mcap_recorder import McapRecorder
from recorders.objectnav import OBJECTNAV
from recorders.task import RecordJob, RecordSummary, Skipped, TaskKind

# Every task kind `doraemon record --task` takes, by name.
TASK_KINDS: dict[str, TaskKind[Any]] = {kind.name: kind for kind in (OBJECTNAV, GOAT)}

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


def task_kind(job: RecordJob) -> TaskKind[Any]:
    """The job's task kind (a usage error naming the known ones)."""
    if job.task not in TASK_KINDS:
        raise UsageError(f"unknown task kind {job.task!r}; use one of {', '.join(TASK_KINDS)}")
    return TASK_KINDS[job.task]


def planned_path(job: RecordJob) -> Path:
    """Where the job's log goes."""
    return _plan(job)[-1]


def _plan(job: RecordJob) -> tuple[Config, NavEnv, TaskKind[Any], Any, Path]:
    """The job's config, environment, task kind, episode and log path."""
    config = Config.from_dict(job.config)
    kind = task_kind(job)
    env = _env(job.house_seed, config)
    episode = kind.episode(env.world, job, config)
    return config, env, kind, episode, Path(job.out_dir) / kind.log_name(episode, config)


def backend_label(config: Config) -> str:
    """The ``vlm_backend`` of the metadata and the eval table: ``standin:<profile>`` for the
    stand-in, else the backend's name."""
    backend = "standin" if config.vlm.backend == "oracle" else config.vlm.backend
    return f"standin:{standin_label(config.vlm)}" if backend == "standin" else backend


def record_episode(job: RecordJob) -> RecordSummary | Skipped:
    """Record one episode of the job's task kind; what it came to, or why it was skipped
    (the log exists, or another live run is recording it). A failure raises its
    :class:`DoraemonError` (an executor carries it back from a worker with
    :func:`~doraemon_replay.runtime.executor.each`).

    The episode is claimed first (an exclusive ``NAME.mcap.claim``), so concurrent
    runs into one folder each record their own episodes; the log is written as
    ``NAME.mcap.partial`` and renamed when finished, so a failed run leaves no
    ``NAME.mcap`` and a re-run records the episode again. The same for every task kind.
    """
    config, env, kind, episode, target = _plan(job)
    got = claim(make_folder(target.parent) / target.name)
    if isinstance(got, Holder):
        return Skipped(job.index, f"{target}: being recorded by {got.describe()}")
    try:
        if target.exists() and not job.overwrite:
            return Skipped(job.index, f"{target}: it exists (pass --force to overwrite it)")
        # A run that died left this unfinished write; the episode is recorded again from scratch.
        partial_path(target).unlink(missing_ok=True)
        recorder: McapRecorder | None = None
        try:
            recorder, agent = recorder_and_agent(job, config, env, kind.recorder,
                                                 timing=job.timing)
            return kind.run(env, agent, episode, recorder)
        except BaseException:
            _abandon(recorder)
            raise
    finally:
        got.release()


def record_new(job: RecordJob) -> RecordSummary:
    """:func:`record_episode` where a skip is an error (a folder of the caller's own): what
    the episode came to, or an :class:`InputError` saying why it was not recorded."""
    res = record_episode(job)
    if isinstance(res, Skipped):
        raise InputError(f"not recorded: {res.reason}")
    return res


R = TypeVar("R", bound=McapRecorder)


def recorder_and_agent(job: RecordJob, config: Config, env: NavEnv, kind: type[R], *,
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


def _abandon(recorder: McapRecorder | None) -> None:
    """Leave a failed episode's log as ``NAME.mcap.partial`` (never under its final name)."""
    if recorder is not None and recorder.writer is not None:
        recorder.writer.abandon()
        recorder.writer = None
