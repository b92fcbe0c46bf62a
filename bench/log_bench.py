"""Log figures: bytes per step (format 1.3 against the same steps in 1.2's and 1.0's PNG encodings),
recording overhead, summary reads and streamed-read memory."""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from bench.common import peak_rss_mib
from bench.workload import STEP, Workload
from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.vlm.cache import CachedVlm
from doraemon_replay.vlm.standin import StandinVlm
from doraemon_replay.world.generator import generate_house
from doraemon_replay.world.parts import detector_labels
from recorders.mcap_recorder import McapRecorder
from recorders.runner import run_episode
from recorders.sim_record import embedder

# The range maximum: no 100 consecutive stop votes fit a 40-step episode, so it runs
# to max_steps (config_ranges caps the value at 100).
LONG = ["stop.consecutive_votes=100", "ablation.nav_ensurance=false"]
PNG_1_0 = [cv2.IMWRITE_PNG_COMPRESSION, 1]  # what the 1.0 writer used


def as_format_1_0(src: Path, dst: Path) -> None:
    """The same log as 1.0 wrote it: RGB as 8-bit PNG, depth and segmentation as 16-bit
    PNG, each in a ``foxglove.CompressedImage``, one chunk per step as the recorder flushes."""
    _rewrite(src, dst, "1.0", png_depth=True)


def as_format_1_2(src: Path, dst: Path) -> None:
    """The same log as 1.2 wrote it: RGB as 8-bit PNG in a ``foxglove.CompressedImage``
    (re-encoded here by OpenCV at zlib level 1; 1.2's own encoder, deleted with format 1.3,
    wrote the Up filter at level 1), depth and segmentation raw as in 1.3."""
    _rewrite(src, dst, "1.2", png_depth=False)


def _rewrite(src: Path, dst: Path, version: str, *, png_depth: bool) -> None:
    png_schema = build_file_descriptor_set(CompressedImage).SerializeToString()
    with src.open("rb") as fin, dst.open("wb") as fout:
        reader = make_reader(fin)
        w = Writer(fout, compression=CompressionType.ZSTD, index_types=IndexType.ALL,
                   enable_crcs=True, enable_data_crcs=True)
        w.start()
        for m in reader.iter_metadata():
            w.add_metadata(m.name, {**m.metadata, "schema_version": version})
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            raw = schema is not None and schema.name == "foxglove.RawImage"
            img = RawImage.FromString(msg.data) if raw else None
            as_png = img is not None and (png_depth or img.encoding == "rgb8")
            if channel.id not in channels:
                if as_png:
                    sid = w.register_schema("foxglove.CompressedImage", "protobuf", png_schema)
                else:
                    key = schema.id if schema else 0
                    if key not in schemas:
                        schemas[key] = w.register_schema(schema.name, schema.encoding,
                                                         schema.data) if schema else 0
                    sid = schemas[key]
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          sid)
            data = msg.data
            if as_png and img is not None:
                if img.encoding == "rgb8":  # OpenCV writes BGR arrays
                    pixels = np.frombuffer(img.data, np.uint8).reshape(img.height, img.width, 3)
                    pixels = np.ascontiguousarray(pixels[..., ::-1])
                else:
                    pixels = np.frombuffer(img.data, "<u2").reshape(img.height, img.width)
                ok, png = cv2.imencode(".png", pixels, PNG_1_0)
                assert ok
                data = CompressedImage(timestamp=img.timestamp, frame_id=img.frame_id,
                                       data=png.tobytes(), format="png").SerializeToString()
            w.add_message(channels[channel.id], log_time=msg.log_time, data=data,
                          publish_time=msg.publish_time, sequence=msg.sequence)
            if channel.topic == STEP:
                w.flush()  # the recorder's chunk per step
        w.finish()


def _episode(out: Path | None, overrides: list[str], index: int = 0
             ) -> tuple[float, int, Path | None, float]:
    """(wall s, steps, log path, CPU s of the process: the writer's threads included)."""
    config = apply_overrides(Config(), overrides)
    env = NavEnv(generate_house(3), config)
    emb = embedder("minilm")
    backend = StandinVlm(config.vlm)
    rec = (McapRecorder(out, config=config, house=env.house, vlm_backend=backend.name,
                        vlm_model=backend.model, embedder=emb.name, overwrite=True)
           if out else None)
    vlm = CachedVlm(backend, mode="record", sink=rec.vlm_sink if rec else None)
    agent = Agent(config, vlm, emb, model=backend.model, labels=detector_labels(env.spec))
    t0, c0 = time.perf_counter(), time.process_time()
    result = run_episode(env, agent, index, observers=[rec] if rec else [], keep_records=False)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    env.close()
    return dt, result.steps, rec.path if rec else None, cpu


READ_SNIPPET = """
import sys
from doraemon_replay.log.reader import EpisodeLog
with EpisodeLog(sys.argv[1]) as log:
    n = sum(1 for _ in log.frames())
print(n)
"""


def _read_rss(path: Path) -> float:
    return peak_rss_mib(READ_SNIPPET, str(path))


def run(work: Workload, rounds: int = 15) -> dict[str, tuple[float, str]]:
    figs: dict[str, tuple[float, str]] = {}
    new_bytes = sum(p.stat().st_size for p in work.logs)
    old_bytes = {"1_0": 0, "1_2": 0}
    for p in work.logs:
        for version, rewrite in (("1_0", as_format_1_0), ("1_2", as_format_1_2)):
            old = work.folder / f"{p.stem}.format-{version}.mcap"
            rewrite(p, old)
            old_bytes[version] += old.stat().st_size
    figs["log_bytes_per_step_640x360"] = (new_bytes / work.steps, "bytes")
    figs["log_bytes_per_step_640x360_format_1_2"] = (old_bytes["1_2"] / work.steps, "bytes")
    figs["log_bytes_per_step_640x360_format_1_0"] = (old_bytes["1_0"] / work.steps, "bytes")
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        steps_cfg = [*LONG, "sim.max_steps=40"]
        _episode(None, steps_cfg)  # warm-up: embedder, GL
        off, on, off_cpu, on_cpu = [], [], [], []
        path = None
        for r in range(rounds):  # the same episode, in pairs, each pair's order swapped
            for out in ((None, tmpd) if r % 2 == 0 else (tmpd, None)):
                dt, _, got, cpu = _episode(out, steps_cfg)
                (on if out else off).append(dt)
                (on_cpu if out else off_cpu).append(cpu)
                path = got or path
        assert path is not None
        # The machine's speed drifts by more than the overhead within a minute, so each
        # recorded run is set against the unrecorded one beside it: the median of the
        # pairs' ratios (the best of each kind, from different minutes, is kept as well).
        figs["record_overhead_ratio"] = (statistics.median(
            a / b for a, b in zip(on, off, strict=True)), "x")
        figs["record_overhead_cpu_ratio"] = (statistics.median(
            a / b for a, b in zip(on_cpu, off_cpu, strict=True)), "x")
        figs["record_overhead_ratio_best_of_each"] = (min(on) / min(off), "x")
        figs["episode_s_recording_off_40_steps"] = (min(off), "s")
        many = tmpd / "many"
        many.mkdir()
        for i in range(1000):
            os.link(path, many / f"log{i:04d}.mcap")
        t0 = time.perf_counter()
        for p in sorted(many.iterdir()):
            with EpisodeLog(p) as log:
                log.topics()
        figs["summary_read_1000_logs_s"] = (time.perf_counter() - t0, "s")
        figs["read_peak_rss_mib_40_steps"] = (_read_rss(path), "MiB")
        (tmpd / "long").mkdir()
        _, long_steps, long_path, _ = _episode(tmpd / "long", [*LONG, "sim.max_steps=500"])
        assert long_path is not None
        figs["read_peak_rss_mib_500_steps"] = (_read_rss(long_path), "MiB")
        figs["long_log_steps"] = (float(long_steps), "steps")
    return figs
