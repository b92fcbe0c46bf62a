"""The metadata's sub-shapes are typed values built in one place each (``SeedsSpec.of``,
``CameraSpec.of``, ...), and a new log's metadata strings are what producers wrote by hand."""

from __future__ import annotations

from pathlib import Path

from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.log.records import (
    AblationSpec,
    CameraSpec,
    Metadata,
    SeedsSpec,
    TaskSpec,
    VlmSpec,
)
from doraemon_replay.types import CameraIntrinsics, Pose, Task
from doraemon_replay.world.episodes import Episode

ROOT = Path(__file__).resolve().parents[1]
PRODUCERS = [ROOT / "recorders" / n for n in ("mcap_recorder.py", "live.py", "goat_record.py",
                                               "ros2_import.py")]
PRODUCERS.append(ROOT / "doraemon_replay" / "replay" / "agent_pass.py")
EPISODE = Episode(house_seed=3, index=1, seed=2**62 + 5, start=Pose(1.0, 2.0, 0.0, 0.5),
                  task=Task("chair"), goal_ids=(4, 7), geodesic_distance=3.25)


def test_each_shape_gives_the_json_producers_built_by_hand() -> None:
    config = apply_overrides(Config(), ["ablation.code_vlm=false"])
    episode = EPISODE
    intr = CameraIntrinsics.from_hfov(160, 90, 79.0)
    assert SeedsSpec.of(episode).to_json() == {
        "house_seed": episode.house_seed, "episode_index": episode.index,
        "episode_seed": episode.seed}
    assert TaskSpec.of(episode.task).to_json() == episode.task.to_dict()
    assert TaskSpec.of("chair").to_json() == {"category": "chair", "instruction": None}
    assert TaskSpec.of(None).to_json() == {"category": None, "instruction": None}
    assert TaskSpec.of(Task("chair", "the red one")).to_json() == {
        "category": "chair", "instruction": "the red one"}
    assert CameraSpec.of(intr).to_json() == intr.to_dict()
    assert AblationSpec.of(config).to_json() == config.to_dict()["ablation"]
    assert AblationSpec.of(config).code_vlm is False
    assert VlmSpec(backend="b", model="m", note="n").to_json() == {
        "backend": "b", "model": "m", "note": "n"}


def test_metadata_of_typed_shapes_is_the_metadata_of_their_json() -> None:
    config = Config()
    episode = EPISODE
    intr = CameraIntrinsics.from_hfov(160, 90, 79.0)
    typed = Metadata.of(source="sim", config=config, task=TaskSpec.of(episode.task),
                        seeds=SeedsSpec.of(episode), camera=CameraSpec.of(intr),
                        vlm=VlmSpec(backend="standin", model="m", note="n"),
                        ablation=AblationSpec.of(config))
    plain = Metadata.of(source="sim", config=config, task=episode.task.to_dict(),
                        seeds={"house_seed": episode.house_seed, "episode_index": episode.index,
                               "episode_seed": episode.seed},
                        camera=intr.to_dict(), vlm={"backend": "standin", "model": "m", "note": "n"},
                        ablation=config.to_dict()["ablation"])
    assert typed.to_mcap() == plain.to_mcap()
    assert typed == plain and isinstance(typed.seeds, dict)
    assert Metadata.problems(typed.to_json()) == []
    again = typed.with_(task=TaskSpec.of("sofa"))
    assert again.task == {"category": "sofa", "instruction": None}


def test_no_producer_builds_a_metadata_shape_by_hand() -> None:
    for p in PRODUCERS:
        text = p.read_text()
        for needle in ('"episode_seed":', '"instruction": None', '"backend":', '["ablation"]',
                       "intrinsics.to_dict()", '"category":'):
            assert needle not in text, f"{p.name} builds a metadata shape by hand ({needle})"
