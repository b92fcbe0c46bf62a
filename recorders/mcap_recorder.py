"""The MCAP recorder: an observer of the episode runner that writes one log per episode.

It wraps the loop (as Gymnasium's ``RecordVideo`` wraps an env): the
simulator and the agent never call it. VLM records reach it through the
response cache's sink the moment they are answered.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from doraemon_replay import __version__
from doraemon_replay.config import Config
from doraemon_replay.log.schema import EPISODE, MEMORY, SCHEMA_VERSION, STEP, TIMING, VLM
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.sim.build import CompiledHouse
from doraemon_replay.types import CameraIntrinsics, Observation
from doraemon_replay.world.episodes import Episode
from recorders.runner import EpisodeObserver, EpisodeResult, StepRecord


def _json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def episode_metadata(*, config: Config, house: CompiledHouse, episode: Episode, vlm_backend: str,
                     vlm_model: str, embedder: str, intrinsics: CameraIntrinsics) -> dict[str, str]:
    """The ``doraemon.episode`` metadata record: everything needed to rebuild the run."""
    note = ("stand-in VLM: answers from the request alone (prompt, images and what a detector "
            "sees in them), with the profile's seeded error model; not a VLM"
            if vlm_backend.startswith("standin") else "live VLM")
    return {
        "schema_version": SCHEMA_VERSION, "toolkit_version": __version__, "source": "sim",
        "config": config.to_json(), "config_hash": config.hash(), "preset": config.preset,
        "house": house.spec.to_json(),
        "episode": _json(episode.to_dict()), "task": _json(episode.task.to_dict()),
        "seeds": _json({"house_seed": episode.house_seed, "episode_index": episode.index,
                        "episode_seed": episode.seed}),
        "vlm": _json({"backend": vlm_backend, "model": vlm_model, "note": note}),
        "embedder": embedder, "camera": _json(intrinsics.to_dict()),
        "ablation": _json(config.to_dict()["ablation"]),
    }


def log_name(episode: Episode, config: Config | None = None) -> str:
    """``house<S>_ep<NNN>_seed<seed>.mcap``, with ``_cfg<digest>`` before the extension when
    the config differs from its preset, so logs of different settings never collide."""
    suffix = ""
    if config is not None and config != preset_or_none(config.preset):
        suffix = f"_cfg{config.hash()[:8]}"
    return f"house{episode.house_seed}_ep{episode.index:03d}_seed{episode.seed}{suffix}.mcap"


def preset_or_none(name: str) -> Config | None:
    from doraemon_replay.config import PRESETS, preset

    return preset(name) if name in PRESETS else None


def step_payload(record: StepRecord, *, min_pixels: int = 50) -> dict[str, Any]:
    """The ``/doraemon/step`` record of one step (``visible_objects``: object ids covering at
    least ``min_pixels`` of the frame's segmentation; null without one)."""
    d = record.decision.as_logged()
    obs = record.observation
    stuck = dict(d["stuck"]) if d.get("stuck") else None
    if stuck is not None:
        stuck["escape"] = d["escape"]["kind"] if d.get("escape") else None
    info = record.info
    visible = None
    if obs.segmentation is not None:
        ids, counts = np.unique(obs.segmentation, return_counts=True)
        visible = [int(i) for i, c in zip(ids, counts, strict=True)
                   if i != 0 and c >= min_pixels]
    return {
        "step": obs.step, "t_ns": obs.t_ns, "pose": obs.pose.to_dict(),
        "pose_after": info["pose_after"].to_dict(), "moved": info["moved"],
        "collided": info["collided"], "action": d["action"], "candidates": d["candidates"],
        "chosen": d["chosen"], "stop_votes": d["stop_votes"],
        "precision_mode": bool(d["precision"]["active"]), "stuck": stuck,
        "retrieval": d["retrieval"], "camera_pose": [float(v) for v in
                                                     obs.t_world_camera.reshape(-1)],
        "visible_objects": visible,
        "decision": d,
    }


class McapRecorder(EpisodeObserver):
    """Writes ``<out>/<log_name>.mcap`` for each episode it observes."""

    def __init__(self, out_dir: Path, *, config: Config, house: CompiledHouse, vlm_backend: str,
                 vlm_model: str, embedder: str, overwrite: bool = False, timing: bool = False) -> None:
        self.out_dir = Path(out_dir)
        self.config = config
        self.house = house
        self.vlm_backend = vlm_backend
        self.vlm_model = vlm_model
        self.embedder = embedder
        self.overwrite = overwrite
        self.timing = timing
        self.writer: LogWriter | None = None
        self.path: Path | None = None
        self._t_ns = 0
        self._intrinsics: CameraIntrinsics | None = None
        self.step_extra: dict[str, Any] = {}  # merged into each step record (GOAT: subgoal)

    def vlm_sink(self, record: dict[str, Any]) -> None:
        if self.writer is not None:
            self.writer.json(VLM, self._t_ns, record)

    def log_path(self, episode: Episode) -> Path:
        return self.out_dir / log_name(episode, self.config)

    def metadata(self, episode: Episode) -> dict[str, str]:
        sim = self.config.sim
        intr = CameraIntrinsics.from_hfov(sim.width, sim.height, sim.hfov_deg)
        return episode_metadata(config=self.config, house=self.house, episode=episode,
                                vlm_backend=self.vlm_backend, vlm_model=self.vlm_model,
                                embedder=self.embedder, intrinsics=intr)

    def opening(self, episode: Episode) -> tuple[set[int], str]:
        """The scene's highlighted objects and the first line on /log."""
        return set(episode.goal_ids), (f"episode {episode.index} of house {episode.house_seed}: "
                                       f"find {episode.task.text} (vlm {self.vlm_backend})")

    def on_start(self, episode: Episode) -> None:
        self.path = self.log_path(episode)
        self.writer = LogWriter(self.path, self.metadata(episode), overwrite=self.overwrite)
        highlight, line = self.opening(episode)
        self.writer.scene(0, self.house.parts(), highlight)
        self.writer.log(0, line)
        self.writer.end_step()
        self._t_ns = 0

    def on_observation(self, obs: Observation) -> None:
        assert self.writer is not None
        self._t_ns = obs.t_ns
        self.writer.frame(obs)

    def on_step(self, record: StepRecord) -> None:
        assert self.writer is not None
        w, t, d = self.writer, record.observation.t_ns, record.decision
        if d.query:
            w.embedding(t, -1, np.asarray(d.query["embedding"], dtype=np.float32), d.query["text"])
        if d.memory_added:
            node = d.memory_added
            w.json(MEMORY, t, {"kind": "node", "step": d.step,
                               "node": {k: v for k, v in node.items() if k != "embedding"}})
            w.embedding(t, int(node["id"]), np.asarray(node["embedding"], dtype=np.float32),
                        str(node["embedded_text"]))
        if d.rebuild:
            w.json(MEMORY, t, {"kind": "rebuild", "step": d.step, "tree": d.rebuild})
        if d.precision_event:
            w.log(t, f"step {d.step}: precision mode {d.precision_event}"
                  + (f" ({d.precision.get('trigger')})" if d.precision_event == "on"
                     else f" ({d.precision.get('off_reason')})"))
        w.json(STEP, t, {**step_payload(record,
                                        min_pixels=self.config.success.min_visible_pixels),
                         **self.step_extra})
        if self.timing:
            w.json(TIMING, t, {"step": d.step})
        w.end_step()

    def on_end(self, result: EpisodeResult) -> None:
        if self.writer is None:
            return
        t = self._t_ns
        if result.records:
            last = result.records[-1]
            t = last.observation.t_ns + int(round(last.info["duration_s"] * 1e9))
        ep = result.episode
        self.writer.json(EPISODE, t, {
            "success": result.success, "spl": result.spl, "path_length": result.path_length,
            "geodesic_distance": ep.geodesic_distance, "steps": result.steps,
            "stop_reason": result.stop_reason, "target": ep.task.category,
            "final_pose": result.final_pose, "found_object": result.found_object,
            "house_seed": ep.house_seed, "episode": ep.index, "interrupted":
                result.stop_reason == "interrupted"})
        self.writer.close()
        self.writer = None
