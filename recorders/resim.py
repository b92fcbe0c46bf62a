"""Closed-loop re-simulation of a sim log: the house rebuilt from the log's spec, the episode
run again in MuJoCo, VLM answers from the log's cache, a new log written."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from doraemon_replay.agent.core import Agent
from doraemon_replay.errors import InputError
from doraemon_replay.files.outputs import make_folder
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.replay.session import rebuild
from doraemon_replay.sim.build import compile_house
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.vlm.backends import make_backend
from doraemon_replay.vlm.cache import CachedVlm, CacheMode, ResponseCache
from doraemon_replay.world.parts import detector_labels
from recorders.goat_record import GoatRecorder, goat_log_name
from recorders.goat_runner import run_goat_episode
from recorders.mcap_recorder import McapRecorder, log_name
from recorders.runner import EpisodeResult, run_episode
from recorders.sim_record import embedder as load_embedder


def resim(path: str | Path, out_dir: str | Path, *, overrides: Iterable[str] = (),
          cache_mode: CacheMode = "replay", vlm: str | None = None, vlm_model: str | None = None,
          vlm_base_url: str | None = None, force: bool = False) -> tuple[Path, EpisodeResult]:
    path, out_dir = Path(path), Path(out_dir)
    with EpisodeLog(path) as log:
        spec, episode = log.house, log.sim_episode
        if log.source != "sim" or spec is None or episode is None:
            raise InputError(f"{path}: a {log.source} log has no house to rebuild; resim takes "
                             "sim logs only")
        goat = log.goat_episode
        backend_label, embedder_name = log.vlm_backend or "standin", log.embedder or "none"
        rb = rebuild(log, overrides)
    target = out_dir / (goat_log_name(goat, rb.config) if goat else log_name(episode, rb.config))
    if target.resolve() == path.resolve():
        raise InputError(f"{target} is the input log; choose another --out folder")
    if target.exists() and not force:
        raise InputError(f"{target} exists; pass --force to overwrite it")
    make_folder(out_dir)
    backend = None
    if cache_mode == "fallback":
        if vlm is None:
            raise InputError("--vlm-cache fallback needs --vlm naming the backend for misses")
        backend = make_backend(vlm, rb.config.vlm, model=vlm_model, base_url=vlm_base_url)
        if rb.embedder is not None:
            rb.embedder.fallback = load_embedder("minilm")
    env = NavEnv(compile_house(spec, rb.config.sim), rb.config)
    recorder = (GoatRecorder if goat else McapRecorder)(out_dir, config=rb.config, house=env.house,
                            vlm_backend=backend_label, vlm_model=rb.model,
                            embedder=embedder_name, overwrite=force)
    cached = CachedVlm(backend, ResponseCache(rb.vlm_records), mode=cache_mode,
                       sink=recorder.vlm_sink)
    agent = Agent(rb.config, cached, rb.embedder, model=rb.model, labels=detector_labels(spec))
    try:
        if goat is not None:
            result = run_goat_episode(env, agent, goat, observers=[recorder],
                                      keep_records=False).episode_result()
        else:
            result = run_episode(env, agent, episode.index, observers=[recorder],
                                 keep_records=False, episode=episode)
    except BaseException:
        # A cache miss or any other failure: remove the unfinished output this command made.
        if recorder.writer is not None:
            recorder.writer.abandon()
            recorder.writer.partial.unlink(missing_ok=True)
        raise
    finally:
        env.close()
    return target, result
