"""MCAP episode logs: round trip, byte-identical recordings, crashes, bad input, Rerun."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.log import schema as topics
from doraemon_replay.log.doctor import check, recover
from doraemon_replay.log.errors import DamagedLog, NewerSchema, NotOurLog
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.world.generator import generate_house
from recorders.mcap_recorder import McapRecorder
from recorders.runner import EpisodeObserver, run_episode
from recorders.sim_record import embedder
from tests.conftest import SHARED

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["sim.width=160", "sim.height=90"]


def record(out: Path, *, index: int = 1, overrides=(), observers=(), house_seed: int = 3):
    from doraemon_replay.agent.core import Agent
    from doraemon_replay.vlm.cache import CachedVlm
    from doraemon_replay.vlm.standin import StandinVlm
    from doraemon_replay.world.parts import detector_labels

    config = apply_overrides(Config(), [*SMALL, *overrides])
    env = NavEnv(generate_house(house_seed), config)
    emb = embedder("minilm")
    backend = StandinVlm(config.vlm)
    rec = McapRecorder(out, config=config, house=env.house, vlm_backend=backend.name,
                       vlm_model=backend.model, embedder=emb.name)
    vlm = CachedVlm(backend, mode="record", sink=rec.vlm_sink)
    agent = Agent(config, vlm, emb, model=backend.model, labels=detector_labels(env.spec))
    result = run_episode(env, agent, index, observers=[rec, *observers])
    env.close()
    return rec.path, result


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("logs")
    path, result = record(out)
    return path, result


def test_round_trip_every_field(recorded):
    path, result = recorded
    with EpisodeLog(path) as log:
        meta = log.metadata
        assert meta["schema_version"] == topics.SCHEMA_VERSION and meta["source"] == "sim"
        assert meta["vlm"]["backend"] == "standin:perfect" and "not a VLM" in meta["vlm"]["note"]
        assert meta["episode"]["index"] == result.episode.index
        assert Config.from_dict(meta["config"]).hash() == meta["config_hash"]
        frames = list(log.frames())
        vlm = list(log.vlm_records())
        episode = log.episode()
        embeddings = [m.data for m in log.messages([topics.EMBEDDING]) if m.data["node"] >= 0]
    assert len(frames) == len(result.records) == result.steps
    for (step, obs), rec in zip(frames, result.records, strict=True):
        seen = rec.observation
        assert np.array_equal(obs.rgb, seen.rgb)
        assert np.array_equal(obs.depth, seen.depth)  # the agent saw the quantised depth
        assert np.array_equal(obs.segmentation, seen.segmentation)
        assert np.array_equal(obs.t_world_camera, seen.t_world_camera)
        assert obs.pose == seen.pose and obs.t_ns == seen.t_ns
        assert step.action is not None and step.action.to_json() == rec.decision.action.to_dict()
        assert step.decision is not None
        logged = step.decision.to_json()
        assert logged["candidates"] == rec.decision.candidates
        assert step.moved == rec.info["moved"]
        assert logged["stuck"] == rec.decision.stuck
    assert [v.key for v in vlm] == [v.key for r in result.records for v in r.decision.vlm]
    assert vlm == [v for r in result.records for v in r.decision.vlm]  # the records as built
    added = [r.decision.memory_added for r in result.records if r.decision.memory_added]
    import base64
    for e, node in zip(embeddings, added, strict=True):
        vec = np.frombuffer(base64.b64decode(e["data_b64"]), "<f4")
        assert np.array_equal(vec, np.asarray(node["embedding"], np.float32))  # exact float32
    assert episode is not None
    assert episode.success == result.success and episode.steps == result.steps
    assert episode.path_length == pytest.approx(sum(s.info["moved"] for s in result.records))


def test_two_recordings_are_byte_identical(tmp_path, recorded):
    path, _ = recorded
    again, _ = record(tmp_path)
    assert again.name == path.name
    assert again.read_bytes() == path.read_bytes()


def test_noisy_profile_recordings_are_byte_identical_and_list_their_errors(tmp_path):
    noisy = ["vlm.standin.profile=noisy", "sim.max_steps=12"]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, _ = record(tmp_path / "a", index=2, overrides=noisy)
    b, _ = record(tmp_path / "b", index=2, overrides=noisy)
    assert a.name == b.name and "_cfg" in a.name  # not the preset: a config suffix
    assert a.read_bytes() == b.read_bytes()
    with EpisodeLog(a) as log:
        assert log.metadata["vlm"]["backend"] == "standin:noisy"
        assert log.metadata["config"]["vlm"]["standin"]["profile"] == "noisy"
        records = list(log.vlm_records())
    assert all(r.source == "standin" and r.model == "standin-1:noisy" for r in records)
    assert all(isinstance(r.injected, list) for r in records)
    assert any(r.injected for r in records)


def test_doctor_and_cli_on_a_healthy_log(recorded, capsys):
    path, result = recorded
    v = check(path)
    assert v.status == "healthy" and v.steps == result.steps and v.exit_code == 0
    assert main(["doctor", str(path)]) == 0
    assert "healthy" in capsys.readouterr().out


def _bad_files(tmp: Path, good: Path) -> dict[str, Path]:
    data = good.read_bytes()
    files = {}
    for name, content in {"empty": b"", "random": os.urandom(4096),
                          "text": b"step,x,y\n0,1,2\n", "truncated": data[: len(data) // 2],
                          "summary_cut": data[:-100]}.items():
        files[name] = tmp / f"{name}.mcap"
        files[name].write_bytes(content)
    return files


def test_bad_inputs_are_one_clear_error_each(tmp_path, recorded):
    path, _ = recorded
    files = _bad_files(tmp_path, path)
    for name in ("empty", "random", "text"):
        with pytest.raises(NotOurLog):
            EpisodeLog(files[name])
        assert check(files[name]).exit_code == 3
    for name in ("truncated", "summary_cut"):
        with pytest.raises(DamagedLog, match="--recover"):
            EpisodeLog(files[name])
        assert check(files[name]).exit_code == 1
    for name, code in (("empty", 3), ("random", 3), ("truncated", 3), ("summary_cut", 3)):
        res = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", "cache", "export",
                              str(files[name]), "--out", str(tmp_path / f"{name}.jsonl")],
                             capture_output=True, text=True, timeout=120)
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert res.returncode == code and len(lines) == 1 and "Traceback" not in res.stderr
    assert path.read_bytes()  # inputs untouched


@pytest.mark.skipif(not (SHARED / "data" / "ros2").is_dir(), reason="../shared is absent")
def test_a_ros2_bag_is_not_ours():
    bag = SHARED / "data" / "ros2" / "nav2_turtlebot.mcap"
    with pytest.raises(NotOurLog, match="ros2"):
        EpisodeLog(bag)
    assert check(bag).status == "foreign"


def test_a_newer_schema_is_refused_by_name(tmp_path, recorded, monkeypatch):
    import doraemon_replay.log.schema as schema

    monkeypatch.setattr(schema, "SCHEMA_VERSION", "2.0")  # what Metadata.of writes
    newer, _ = record(tmp_path, overrides=["sim.max_steps=2"])
    with pytest.raises(NewerSchema, match=r"2\.0 is newer.*doraemon-replay"):
        EpisodeLog(newer)
    assert check(newer).exit_code == 3


def test_recover_a_truncated_log_and_doctor_accepts_it(tmp_path, recorded):
    path, result = recorded
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.7)])
    out = tmp_path / "salvaged.mcap"
    steps, lacks = recover(cut, out)
    assert 0 < steps < result.steps and lacks == ["episode record"]
    v = check(out)
    assert v.status == "healthy" and v.steps == steps and "recovered" in " ".join(v.notes)
    with pytest.raises(Exception, match="exists"):
        recover(cut, out)  # never overwrites
    assert cut.read_bytes() == data[: int(len(data) * 0.7)]


KILL_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {root!r})
    from pathlib import Path
    from recorders.runner import EpisodeObserver
    from tests.test_log import record

    class Tell(EpisodeObserver):
        def on_step(self, record):
            print("step", record.decision.step, flush=True)

    record(Path({out!r}), index=0, overrides=["sim.max_steps=40", "stop.consecutive_votes=99"],
           observers=[Tell()])
""")


def test_sigkill_mid_episode_leaves_every_completed_step(tmp_path):
    out = tmp_path / "killed"
    out.mkdir()
    script = KILL_SCRIPT.format(root=str(ROOT), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "MUJOCO_GL": "egl"})
    reported = -1
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("step"):
            reported = int(line.split()[1])
            if reported >= 7:
                break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert list(out.glob("*.mcap")) == []  # an unfinished log never has the final name
    [log] = list(out.glob("*.mcap.partial"))
    assert check(log).status == "damaged"
    salvaged = tmp_path / "salvaged.mcap"
    steps, _ = recover(log, salvaged)
    # Steps whose writes were flushed survive; the writer runs at most a few steps behind.
    assert reported - 3 <= steps <= reported + 2
    with EpisodeLog(salvaged) as rec:
        frames = list(rec.frames())
    assert [s.step for s, _ in frames] == list(range(steps))


def test_ctrl_c_finishes_the_file_and_marks_it_interrupted(tmp_path):
    class Interrupt(EpisodeObserver):
        def on_step(self, record):
            if record.decision.step == 3:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        record(tmp_path, index=0, overrides=["stop.consecutive_votes=99"],
               observers=[Interrupt()])
    [log] = list(tmp_path.glob("*.mcap"))
    with EpisodeLog(log) as opened:
        episode = opened.episode()
    assert episode.stop_reason == "interrupted" and episode.interrupted is True
    assert check(log).status == "interrupted" and check(log).exit_code == 1


def test_rerun_opens_a_log_with_images_and_poses(tmp_path, recorded):
    path, _ = recorded
    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent))
    if rerun is None:
        pytest.fail("the rerun CLI of rerun-sdk is not installed (the viz extra)")
    rrd = tmp_path / "x.rrd"
    subprocess.run([rerun, "mcap", "convert", str(path), "-o", str(rrd)], check=True,
                   capture_output=True, timeout=120)
    subprocess.run([rerun, "rrd", "verify", str(rrd)], check=True, capture_output=True,
                   timeout=120)
    stats = subprocess.run([rerun, "rrd", "stats", str(rrd)], check=True, capture_output=True,
                           text=True, timeout=120).stdout
    for entity in ("/camera/rgb", "/camera/depth", "/pose", "/tf", "/doraemon/step"):
        assert entity in stats, entity


def test_record_cli_skips_existing_logs(tmp_path):
    args = ["record", "--house-seed", "3", "--episodes", "1", "--out", str(tmp_path),
            "--max-steps", "2", "--set", "sim.width=160", "--set", "sim.height=90"]
    assert main(args) == 0
    [log] = list(tmp_path.glob("*.mcap"))
    before = log.read_bytes()
    res = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and "skip" in res.stdout and log.read_bytes() == before
    cache = tmp_path / "c.jsonl"
    assert main(["cache", "export", str(log), "--out", str(cache)]) == 0
    assert json.loads(cache.read_text().splitlines()[0])["format"] == "doraemon-vlm-cache"


def test_files_do_not_depend_on_the_worker_count(tmp_path):
    common = ["record", "--house-seed", "2", "--episodes", "2", "--max-steps", "3",
              "--set", "sim.width=160", "--set", "sim.height=90"]
    assert main([*common, "--out", str(tmp_path / "one")]) == 0
    assert main([*common, "--out", str(tmp_path / "two"), "--workers", "2"]) == 0
    one = sorted((tmp_path / "one").glob("*.mcap"))
    two = sorted((tmp_path / "two").glob("*.mcap"))
    assert [p.name for p in one] == [p.name for p in two] and len(one) == 2
    for a, b in zip(one, two, strict=True):
        assert a.read_bytes() == b.read_bytes()
