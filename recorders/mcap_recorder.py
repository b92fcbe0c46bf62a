"""The MCAP recorder: an observer of the episode runner that writes one log per episode.

It wraps the loop (as Gymnasium's ``RecordVideo`` wraps an env): the
simulator and the agent never call it. VLM records reach it through the
response cache's sink the moment they are answered.
"""

from __future__ import annotations

from pathlib import Path

from doraemon_replay.config import Config
from doraemon_replay.log.interrupted import free_name
from doraemon_replay.log.records import (
    AblationSpec,
    CameraSpec,
    EpisodeRecord,
    Metadata,
    PoseRecord,
    SeedsSpec,
    StepRecord,
    TaskSpec,
    TimingRecord,
    VlmRecord,
    VlmSpec,
    step_record,
    write_decision,
)
from doraemon_replay.log.writer import LogWriter, visible_ids
from doraemon_replay.sim.build import CompiledHouse
from doraemon_replay.types import CameraIntrinsics, Observation
from doraemon_replay.world.episodes import Episode
from recorders.runner import EpisodeObserver, EpisodeResult
from recorders.runner import StepResult as RunStep


def episode_metadata(*, config: Config, house: CompiledHouse, episode: Episode, vlm_backend: str,
                     vlm_model: str, embedder: str, intrinsics: CameraIntrinsics) -> Metadata:
    """The ``doraemon.episode`` metadata record: everything needed to rebuild the run."""
    note = ("stand-in VLM: answers from the request alone (prompt, images and what a detector "
            "sees in them), with the profile's seeded error model; not a VLM"
            if vlm_backend.startswith("standin") else "live VLM")
    return Metadata.of(
        source="sim", config=config, house=house.spec.to_dict(), episode=episode.to_dict(),
        task=TaskSpec.of(episode.task), seeds=SeedsSpec.of(episode),
        vlm=VlmSpec(backend=vlm_backend, model=vlm_model, note=note), embedder=embedder,
        camera=CameraSpec.of(intrinsics), ablation=AblationSpec.of(config))


def cfg_suffix(config: Config | None) -> str:
    """``_cfg<digest>`` when the config differs from its preset, so logs of different
    settings never collide; empty otherwise."""
    if config is not None and config != preset_or_none(config.preset):
        return f"_cfg{config.hash()[:8]}"
    return ""


def log_name(episode: Episode, config: Config | None = None) -> str:
    """``house<S>_ep<NNN>_seed<seed>.mcap`` (``_cfg<digest>`` before the extension)."""
    return (f"house{episode.house_seed}_ep{episode.index:03d}_seed{episode.seed}"
            f"{cfg_suffix(config)}.mcap")


def preset_or_none(name: str) -> Config | None:
    from doraemon_replay.config import PRESETS, preset

    return preset(name) if name in PRESETS else None


def visible_objects(obs: Observation, min_pixels: int) -> list[int] | None:
    """Object ids covering at least ``min_pixels`` of the frame's segmentation (None without)."""
    return None if obs.segmentation is None else visible_ids(obs.segmentation, min_pixels)


def step_payload(record: RunStep, *, min_pixels: int = 50, subgoal: int | None = None,
                 visible: bool = True) -> StepRecord:
    """The ``/doraemon/step`` record of one simulated step (``visible`` False: without its
    ``visible_objects``, which :meth:`LogWriter.step` fills on the writer thread)."""
    obs, info = record.observation, record.info
    return step_record(step=obs.step, t_ns=obs.t_ns, pose=obs.pose, decision=record.decision,
                       pose_after=info["pose_after"], moved=info["moved"],
                       collided=info["collided"], t_world_camera=obs.t_world_camera,
                       visible_objects=visible_objects(obs, min_pixels) if visible else None,
                       subgoal=subgoal)


def end_time(result: EpisodeResult, t_ns: int) -> int:
    """The episode record's time: the end of the last step's move."""
    if result.records:
        last = result.records[-1]
        return last.observation.t_ns + int(round(last.info["duration_s"] * 1e9))
    return t_ns


def episode_record(result: EpisodeResult) -> EpisodeRecord:
    """The ``/doraemon/episode`` record of a simulated episode."""
    ep = result.episode
    return EpisodeRecord(
        success=result.success, spl=result.spl, path_length=result.path_length,
        geodesic_distance=ep.geodesic_distance, steps=result.steps,
        stop_reason=result.stop_reason, target=ep.task.category, final_pose=PoseRecord(**result.final_pose),
        found_object=result.found_object, house_seed=ep.house_seed, episode=ep.index,
        interrupted=result.stop_reason == "interrupted")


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
        self.subgoal: int | None = None  # GOAT: the subgoal index each step record holds

    def vlm_sink(self, record: VlmRecord) -> None:
        if self.writer is not None:
            self.writer.record(self._t_ns, record)

    def log_path(self, episode: Episode) -> Path:
        return self.out_dir / log_name(episode, self.config)

    def metadata(self, episode: Episode) -> Metadata:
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

    def on_step(self, record: RunStep) -> None:
        assert self.writer is not None
        w, t, d = self.writer, record.observation.t_ns, record.decision
        write_decision(w, t, d)
        min_pixels = self.config.success.min_visible_pixels
        w.step(t, step_payload(record, min_pixels=min_pixels, subgoal=self.subgoal, visible=False),
               segmentation=record.observation.segmentation, min_pixels=min_pixels)
        if self.timing:
            w.record(t, TimingRecord(step=d.step))
        w.end_step()

    def episode_record(self, result: EpisodeResult) -> EpisodeRecord:
        return episode_record(result)

    def on_end(self, result: EpisodeResult) -> None:
        if self.writer is None:
            return
        self.writer.record(end_time(result, self._t_ns), self.episode_record(result))
        if result.stop_reason == "interrupted":
            # Not the episode asked for: kept beside it under a name that says so, so that a
            # re-run of the command records NAME.mcap again (doraemon_replay.log.interrupted).
            self.writer.path = self.path = free_name(self.writer.path)
        self.writer.close()
        self.writer = None
