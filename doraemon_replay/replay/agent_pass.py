"""The open-loop agent pass: what DORAEMON's memory would have built and retrieved on a
robot's own run, written as a new log beside the robot's.

The dorsal stream (captions through the chosen VLM, cached; embeddings;
topological map, hierarchy, retrieval for the user's task) and the stuck
detector run along the recorded path; nothing is driven.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from doraemon_replay.agent.core import Agent
from doraemon_replay.config import apply_overrides
from doraemon_replay.errors import InputError
from doraemon_replay.files.outputs import check_output
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import (
    EpisodeRecord,
    TaskSpec,
    VlmSpec,
    step_record,
    write_decision,
)
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.numeric.quantize import depth_to_mm
from doraemon_replay.types import Task
from doraemon_replay.vlm.backends import OLD_NAMES, make_backend
from doraemon_replay.vlm.cache import CachedVlm
from doraemon_replay.vlm.embedders import make_embedder

STANDIN_NOTE = ("the stand-in cannot caption robot frames: it reads what a detector sees in "
                "an image, and a robot frame has no segmentation; its captions say so. Use "
                "--vlm gemini or --vlm openai for real captions")


def agent_pass(path: str | Path, out: str | Path, *, task: str | None, vlm: str = "standin",
               vlm_model: str | None = None, vlm_base_url: str | None = None,
               overrides: list[str] | None = None, embedder: str = "minilm",
               force: bool = False) -> dict[str, Any]:
    path, out = Path(path), Path(out)
    check_output(out, force=force, inputs=[path])  # by inode: a link to the log is the log
    with EpisodeLog(path) as log:
        logged_task = log.task
        category = task or (logged_task.category if logged_task else None)
        if not category:
            raise InputError(f"{path}: name the task the memory should serve: --task CATEGORY")
        config = apply_overrides(log.config, overrides or [])
        vlm = OLD_NAMES.get(vlm, vlm)
        config = apply_overrides(config, [f"vlm.backend={vlm}"])
        backend = make_backend(vlm, config.vlm, model=vlm_model, base_url=vlm_base_url)
        model = str(getattr(backend, "model", "") or vlm)
        label = str(getattr(backend, "name", vlm)) if vlm == "standin" else vlm
        emb = make_embedder(embedder)
        meta = log.meta.with_(
            config=config.to_dict(), config_hash=config.hash(),
            task=TaskSpec.of(category),
            vlm=VlmSpec(backend=label, model=model,
                        note=STANDIN_NOTE if vlm == "standin" else "live VLM"),
            embedder=emb.name, agent_pass="true", agent_pass_of=path.name)
        writer = LogWriter(out, meta, overwrite=force)
        t_now = [0]
        cached = CachedVlm(backend, mode="record", sink=lambda r: writer.record(t_now[0], r))
        agent = Agent(config, cached, emb, model=model)
        agent.reset(Task(category), seed=log.seeds.episode_seed or 0)
        steps, path_length = 0, 0.0
        try:
            for step, obs in log.frames(segmentation=False):
                t_now[0] = obs.t_ns
                writer.robot_frame(obs.t_ns, obs.pose, rgb=obs.rgb, depth_mm=depth_to_mm(obs.depth),
                                   intrinsics=obs.intrinsics, t_world_camera=obs.t_world_camera)
                d = agent.perceive(obs, Task(category))
                write_decision(writer, obs.t_ns, d)
                rec = step
                mine = step_record(step=rec.step, t_ns=rec.t_ns, pose=obs.pose, decision=d)
                writer.record(obs.t_ns, rec.open_loop(mine.decision))
                path_length += rec.moved or 0.0
                writer.end_step()
                steps += 1
            if steps == 0:
                raise InputError(f"{path}: the agent pass needs camera images (RGB and depth); "
                                 "this log has none")
            # A robot log cut before its end has no episode record: its steps stand for it.
            episode = log.episode_record() or EpisodeRecord(
                steps=steps, stop_reason="unknown", path_length=path_length)
            writer.record(t_now[0], episode.replace(target=category))
        except BaseException:
            writer.abandon()
            writer.partial.unlink(missing_ok=True)
            raise
        writer.close()
    return {"out": str(out), "steps": steps, "nodes": len(agent.topo), "vlm": vlm,
            "note": STANDIN_NOTE if vlm == "standin" else None}
