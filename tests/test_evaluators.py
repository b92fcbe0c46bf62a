"""Evaluators against numbers no one here chose, and their invariants."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer

from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.log.records import EpisodeRecord, StepRecord
from doraemon_replay.types import CameraIntrinsics
from evaluators.logs import episode_row, evaluate_log
from evaluators.measures import (
    AoriPaperMeasure,
    AoriPositionMeasure,
    DiscreteSteps,
    EvalStep,
    PathLength,
    Spl,
    StuckAnalysis,
    Success,
    evaluate_episode,
)
from evaluators.table import bootstrap_difference

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


def step(i, x=0.0, y=0.0, yaw=0.0, moved=0.0, action=("move", 0.0, 0.0), **extra):
    return StepRecord.from_json({
        "step": i, "t_ns": i, "pose": {"x": x, "y": y, "z": 0.0, "yaw": yaw},
        "pose_after": {"x": x, "y": y, "z": 0.0, "yaw": yaw}, "moved": moved,
        "action": {"type": action[0], "r": action[1], "theta": action[2]}, **extra})


def ended(success, geo):
    return EpisodeRecord(steps=1, stop_reason="agent_stop", path_length=0.0, success=success,
                         geodesic_distance=geo)


def test_spl_as_habitat_defines_it():
    ms = (PathLength, Success, Spl)
    fail = evaluate_episode([step(0, moved=3.0)], ended(False, 3.0),
                            measures=ms)
    assert fail["spl"] == 0.0
    best = evaluate_episode([step(0, moved=3.0)], ended(True, 3.0),
                            measures=ms)
    assert best["spl"] == 1.0
    longer = evaluate_episode([step(0, moved=2.0), step(1, moved=4.0)],
                              ended(True, 3.0), measures=ms)
    assert longer["spl"] == pytest.approx(0.5)
    robot = evaluate_episode([step(0, moved=2.0)], None, measures=ms)
    assert robot["spl"] is None and robot["success"] is None


def test_step_conversion_table_of_the_paper():
    cfg = apply_overrides(Config(), ["steps.delta_theta_deg=25"])
    steps = [step(0, action=("move", 1.27, math.radians(53))),
             step(1, action=("move", 1.7, math.radians(60))),
             step(2, action=("move", 1.1, math.radians(93))), step(3, action=("stop", 0, 0))]
    assert evaluate_episode(steps, None, cfg, measures=(DiscreteSteps,))["discrete_steps"] == \
        9 + 10 + 9 + 1


def _camera():
    intr = CameraIntrinsics.from_hfov(160, 90, 131.0)
    pitch = -0.45
    fwd = np.array([math.cos(pitch), 0.0, math.sin(pitch)])
    right = np.array([0.0, -1.0, 0.0])
    t = np.eye(4)
    t[:3, :3] = np.stack([right, np.cross(fwd, right), fwd], axis=1)
    t[:3, 3] = [0.0, 0.0, 1.5]
    return intr, t


def test_paper_aori_case_one_staying_still_gives_one():
    from tests.test_agent_parts import floor_depth

    intr, t = _camera()
    depth = floor_depth(intr, t)
    steps = [EvalStep(step(i, camera_pose=t.reshape(-1).tolist()), _depth=lambda: depth,
                      intrinsics=intr.matrix()) for i in range(100)]
    res = evaluate_episode(steps, None, measures=(AoriPaperMeasure,))
    assert res["aori_paper"] == 1.0
    assert all(0.0 <= v <= 1.0 for v in res["aori_paper_series"])


def test_paper_aori_is_stable_across_strides():
    values = []
    longest = max(GOLDEN, key=lambda p: p.stat().st_size)  # a few steps make AORI jumpy
    for stride in (2, 4, 8):
        cfg = apply_overrides(Config(), [f"aori.pixel_stride={stride}", "sim.width=160",
                                         "sim.height=90"])
        values.append(evaluate_log(longest, cfg)["aori_paper"])
    assert max(values) - min(values) <= 0.05, values


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-3, 3)), min_size=1,
                max_size=40), st.booleans(), st.floats(0.1, 20))
def test_invariants_on_random_paths(path, success, geo):
    steps = []
    prev = (0.0, 0.0)
    for i, (x, y, yaw) in enumerate(path):
        moved = math.hypot(x - prev[0], y - prev[1])
        steps.append(step(i, x, y, yaw, moved=moved))
        prev = (x, y)
    res = evaluate_episode(steps, ended(success, geo),
                           measures=(PathLength, Success, Spl, AoriPositionMeasure, StuckAnalysis))
    assert 0.0 <= res["spl"] <= float(success)
    assert 0.0 <= res["aori_position"] <= 1.0
    s = Config().stuck
    first_possible = s.window - 1 + s.consecutive - 1
    assert not any(res["stuck"]["flags"][:first_possible])
    assert all(v is None for v in res["stuck"]["scores"][: s.window - 1])


def _rechunk(src: Path, dst: Path, chunk_size: int) -> None:
    with src.open("rb") as fin, dst.open("wb") as fout:
        reader = make_reader(fin)
        w = Writer(fout, chunk_size=chunk_size)
        w.start()
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        sids, cids = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema.id not in sids:
                sids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in cids:
                cids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                      sids[schema.id])
            w.add_message(cids[channel.id], msg.log_time, msg.data, msg.publish_time)
        w.finish()


def test_results_do_not_depend_on_how_the_log_is_chunked(tmp_path):
    base = json.dumps(evaluate_log(GOLDEN[0]), sort_keys=True, default=str)
    for size in (1024, 10_000_000):
        copy = tmp_path / f"c{size}.mcap"
        _rechunk(GOLDEN[0], copy, size)
        assert json.dumps(evaluate_log(copy), sort_keys=True, default=str) == base


def test_rows_have_the_stable_columns():
    row = episode_row(GOLDEN[0])
    for col in ("success", "spl", "path_length", "geodesic_distance", "steps", "discrete_steps",
                "aori_paper", "aori_position", "log", "source", "house_seed", "episode", "target",
                "vlm_backend", "vlm_model", "embedder", "config_hash", "ablation_dorsal_stream"):
        assert col in row, col
    assert row["vlm_backend"] == "standin:perfect" and row["first_target_visible_step"] is not None


def test_bootstrap_is_seeded():
    a, b = np.array([0.0, 1, 0, 1]), np.array([1.0, 1, 1, 0])
    assert bootstrap_difference(a, b) == bootstrap_difference(a, b)
    d, lo, hi = bootstrap_difference(a, b)
    assert lo <= d <= hi and d == pytest.approx(0.25)


def cli(*args):
    return subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args],
                          capture_output=True, text=True, timeout=300)


def test_eval_cli_table_parquet_csv_json_and_plots(tmp_path):
    out, csv, plots = tmp_path / "r.parquet", tmp_path / "r.csv", tmp_path / "plots"
    res = cli("eval", *map(str, GOLDEN), "--out", str(out), "--csv", str(csv), "--plots", str(plots))
    assert res.returncode == 0, res.stderr
    assert "SR (%)" in res.stdout and "AORI paper" in res.stdout and "not a VLM" in res.stdout
    table = pd.read_parquet(out)
    assert len(table) == len(GOLDEN) and (table["log"] == [p.name for p in GOLDEN]).all()
    assert len(pd.read_csv(csv)) == len(GOLDEN)
    pngs = sorted(p.name for p in plots.glob("*.png"))
    assert "groups.png" in pngs and len(pngs) == 2 * len(GOLDEN) + 1
    res = cli("eval", *map(str, GOLDEN), "--json")
    rows = json.loads(res.stdout)  # standard output holds the JSON and nothing else
    assert [r["log"] for r in rows] == [p.name for p in GOLDEN]


def test_eval_skips_unreadable_logs_and_compares_two_groups(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"nope")
    res = cli("eval", str(GOLDEN[0]), str(junk), "--by", "house_seed")
    assert res.returncode == 0 and "skipped" in res.stderr and "junk.mcap" in res.stderr
    assert cli("eval", str(GOLDEN[0]), str(junk), "--strict").returncode == 3
    assert cli("eval", str(junk)).returncode == 3
    many = cli("eval", *map(str, GOLDEN), "--by", "house_seed")
    # Several groups: each is compared with the first (the baseline of an ablation table).
    groups = sorted({int(p.name.split("_")[0][5:]) for p in GOLDEN})
    assert many.stdout.count("bootstrap CI") == len(groups) - 1
    assert "(5 minus 3)" in many.stdout and "SR 95% CI" in many.stdout
    pair = cli("eval", str(GOLDEN[0]), str(GOLDEN[1]), "--by", "house_seed")
    assert "bootstrap CI" in pair.stdout


def test_eval_reads_sweep_tables(tmp_path):
    table = tmp_path / "sweep.parquet"
    assert cli("sweep", *map(str, GOLDEN[:2]), "--grid", "retrieval.top_k=4,8", "--out",
               str(table)).returncode == 0
    res = cli("eval", str(table))
    assert res.returncode == 0 and "retrieval.top_k=4" in res.stdout and "2 settings" in res.stdout


def test_segmentation_stays_bytes_until_a_measure_asks_and_then_decodes_as_before():
    from doraemon_replay.log import schema as topics
    from doraemon_replay.log.reader import EpisodeLog, image_pixels
    from evaluators.logs import eval_steps
    from evaluators.measures import FirstTargetVisible

    with EpisodeLog(GOLDEN[0]) as log:
        plain = [image_pixels(m.data).astype(np.int32)
                 for m in log.messages([topics.SEGMENTATION])]
        raw = [m.data for m in log.messages([topics.SEGMENTATION],
                                            undecoded=(topics.SEGMENTATION,))]
        steps = list(eval_steps(log, {"segmentation"}))
        meta = log.metadata
    assert raw and all(isinstance(r, memoryview) and r.readonly for r in raw)  # views, no copy
    assert len(steps) == len(plain)
    for es, seg in zip(steps, plain, strict=True):
        np.testing.assert_array_equal(es.segmentation(), seg)
    # without the recorder's visible-object lists the measure reads the images: same step
    listed, from_images = FirstTargetVisible(Config()), FirstTargetVisible(Config())
    listed.reset(None, meta)
    from_images.reset(None, meta)
    for es in steps:
        listed.update(es, {})
        bare = es.record.replace(visible_objects=None)
        from_images.update(EvalStep(bare, _segmentation=es.segmentation), {})
    assert listed.result({}) is not None
    assert from_images.result({}) == listed.result({})


def test_an_undecodable_image_message_is_a_damaged_log_line(tmp_path):
    from doraemon_replay.log.errors import DamagedLog
    from doraemon_replay.log.reader import decode_message

    with pytest.raises(DamagedLog, match="truncated or damaged log"):
        decode_message(tmp_path / "x.mcap", "foxglove.RawImage", b"\xff\xff\xff")
