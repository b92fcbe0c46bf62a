"""The open-loop agent pass: what DORAEMON's memory would have built and retrieved on a
robot's own run, written as a new log beside the robot's.

The dorsal stream (captions through the chosen VLM, cached; embeddings;
topological map, hierarchy, retrieval for the user's task) and the stuck
detector run along the recorded path; nothing is driven.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.embedders import make_embedder
from doraemon_replay.errors import InputError
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.schema import EPISODE, MEMORY, STEP, VLM
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.quantize import depth_to_mm
from doraemon_replay.types import Task
from doraemon_replay.vlm.backends import OLD_NAMES, make_backend
from doraemon_replay.vlm.cache import CachedVlm

STANDIN_NOTE = ("the stand-in cannot caption robot frames: it reads what a detector sees in "
                "an image, and a robot frame has no segmentation; its captions say so. Use "
                "--vlm gemini or --vlm openai for real captions")


def agent_pass(path: str | Path, out: str | Path, *, task: str | None, vlm: str = "standin",
               vlm_model: str | None = None, vlm_base_url: str | None = None,
               overrides: list[str] | None = None, embedder: str = "minilm",
               force: bool = False) -> dict[str, Any]:
    path, out = Path(path), Path(out)
    if out.exists() and not force:
        raise InputError(f"{out} exists; pass --force to overwrite it")
    if out.resolve() == path.resolve():
        raise InputError(f"{out} is the input log; the agent pass writes a new one")
    with EpisodeLog(path) as log:
        meta = dict(log.raw_metadata)
        logged_task = (log.metadata.get("task") or {}).get("category") if isinstance(
            log.metadata.get("task"), dict) else None
        category = task or logged_task
        if not category:
            raise InputError(f"{path}: name the task the memory should serve: --task CATEGORY")
        base = log.metadata.get("config")
        config = apply_overrides(Config.from_dict(base) if isinstance(base, dict) else Config(),
                                 overrides or [])
        vlm = OLD_NAMES.get(vlm, vlm)
        config = apply_overrides(config, [f"vlm.backend={vlm}"])
        backend = make_backend(vlm, config.vlm, model=vlm_model, base_url=vlm_base_url)
        model = str(getattr(backend, "model", "") or vlm)
        label = str(getattr(backend, "name", vlm)) if vlm == "standin" else vlm
        emb = make_embedder(embedder)
        meta.update({"config": config.to_json(), "config_hash": config.hash(),
                     "task": json.dumps({"category": category, "instruction": None}),
                     "vlm": json.dumps({"backend": label, "model": model,
                                        "note": STANDIN_NOTE if vlm == "standin" else "live VLM"}),
                     "embedder": emb.name, "agent_pass": "true", "agent_pass_of": path.name})
        writer = LogWriter(out, meta, overwrite=force)
        t_now = [0]
        cached = CachedVlm(backend, mode="record",
                           sink=lambda r: writer.json(VLM, t_now[0], r))
        agent = Agent(config, cached, emb, model=model)
        agent.reset(Task(category), seed=int((log.metadata.get("seeds") or {}).get(
            "episode_seed", 0)) if isinstance(log.metadata.get("seeds"), dict) else 0)
        steps = 0
        try:
            for step, obs in log.frames(segmentation=False):
                t_now[0] = obs.t_ns
                writer.robot_frame(obs.t_ns, obs.pose, rgb=obs.rgb, depth_mm=depth_to_mm(obs.depth),
                                   intrinsics=obs.intrinsics, t_world_camera=obs.t_world_camera)
                d = agent.perceive(obs, Task(category))
                if d.query:
                    writer.embedding(obs.t_ns, -1, np.asarray(d.query["embedding"], np.float32),
                                     d.query["text"])
                if d.memory_added:
                    node = d.memory_added
                    writer.json(MEMORY, obs.t_ns, {"kind": "node", "step": d.step, "node": {
                        k: v for k, v in node.items() if k != "embedding"}})
                    writer.embedding(obs.t_ns, int(node["id"]),
                                     np.asarray(node["embedding"], np.float32),
                                     str(node["embedded_text"]))
                if d.rebuild:
                    writer.json(MEMORY, obs.t_ns, {"kind": "rebuild", "step": d.step,
                                                   "tree": d.rebuild})
                logged = d.as_logged()
                writer.json(STEP, obs.t_ns, {**step, "stuck": logged["stuck"],
                                             "retrieval": logged["retrieval"], "decision": logged})
                writer.end_step()
                steps += 1
            if steps == 0:
                raise InputError(f"{path}: the agent pass needs camera images (RGB and depth); "
                                 "this log has none")
            episode = log.episode() or {}
            writer.json(EPISODE, t_now[0], {**episode, "target": category})
        except BaseException:
            writer.abandon()
            writer.partial.unlink(missing_ok=True)
            raise
        writer.close()
    return {"out": str(out), "steps": steps, "nodes": len(agent.topo), "vlm": vlm,
            "note": STANDIN_NOTE if vlm == "standin" else None}
