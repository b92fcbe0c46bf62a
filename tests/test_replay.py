"""Replay: readable first divergences, resim, what-if by hand; the goldens replay in every
full pytest run through the plugin (doraemon_replay.testing.pytest_plugin, see pyproject.toml)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer

from doraemon_replay.agent import retrieval as retrieval_module
from doraemon_replay.cli.main import main
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.replay.strict import replay_log
from doraemon_replay.replay.whatif import spans, whatif_log
from doraemon_replay.types import Action

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args],
                          capture_output=True, text=True, timeout=300)


def test_there_are_golden_logs():
    assert len(GOLDEN) >= 3


def test_the_suite_replays_every_golden_through_the_plugin():
    """pytest without path arguments (`make test`) collects each golden as a strict replay
    (the doraemon_golden ini option); tests/data stands in for testpaths to keep this cheap."""
    import os

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    res = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-p", "no:cacheprovider",
                          "-o", "testpaths=tests/data"], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=300)
    collected = {line for line in res.stdout.splitlines() if line.endswith("::strict_replay")}
    assert collected == {f"fixtures/golden/{log.name}::strict_replay" for log in GOLDEN}, \
        res.stdout + res.stderr


def test_a_changed_retrieval_weight_is_named_at_the_first_divergent_step(monkeypatch):
    import dataclasses

    real = retrieval_module.score

    def heavier_semantics(node, node_id, level, q, cfg):  # a deliberate code change
        return real(node, node_id, level, q, dataclasses.replace(cfg, w_sem=cfg.w_sem + 0.1))

    monkeypatch.setattr(retrieval_module, "score", heavier_semantics)
    report = replay_log(GOLDEN[0])
    assert not report.ok
    first = report.first
    assert first.step == 0  # the first step retrieves from the first memory node
    assert first.field.startswith("retrieval.ranked[0].score")
    text = first.describe()
    assert "step 0" in text and "logged" in text and "replayed" in text
    assert "Relevant memory" in text  # and the prompt it changed


def test_replay_gives_the_collector_back_every_object_it_froze(tmp_path):
    # replay_log freezes the objects older than the log for the collector's passes; after a
    # replay, a divergent one and one that cannot read its log, none is left frozen.
    import gc

    before = gc.get_freeze_count()
    assert replay_log(GOLDEN[0]).ok
    assert replay_log(GOLDEN[0], overrides=["retrieval.w_sem=0.9"]).first is not None
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a log")
    try:
        replay_log(junk)
    except Exception:  # the reader's own error; only the collector's state matters here
        pass
    assert gc.get_freeze_count() == before


def test_cli_exit_codes_and_report(tmp_path):
    res = cli("replay", *map(str, GOLDEN), "--report", str(tmp_path / "r.json"))
    assert res.returncode == 0 and f"{len(GOLDEN)} matched, 0 diverged, 0 unreadable" in res.stdout
    assert (tmp_path / "r.json").exists()
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"junk")
    res = cli("replay", str(GOLDEN[0]), str(junk))
    assert res.returncode == 3 and "unreadable" in res.stdout + res.stderr
    res = cli("whatif", str(GOLDEN[0]), "--set", "retrieval.topk=3")
    assert res.returncode == 2 and "retrieval.top_k" in res.stderr
    res = cli("whatif", str(GOLDEN[0]), "--set", "retrieval.top_k=many")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1


def _copy_without_one_vlm_record(src: Path, dst: Path, role: str) -> dict:
    dropped = {}
    with src.open("rb") as fin, dst.open("wb") as fout:
        reader = make_reader(fin)
        w = Writer(fout)
        w.start()
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        schema_ids, channel_ids = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if channel.topic == "/doraemon/vlm" and not dropped:
                import json

                rec = json.loads(msg.data)
                if rec["role"] == role and rec["step"] == 2:
                    dropped = rec
                    continue
            if schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = w.register_channel(channel.topic,
                                                             channel.message_encoding,
                                                             schema_ids[schema.id])
            w.add_message(channel_ids[channel.id], msg.log_time, msg.data, msg.publish_time)
        w.finish()
    return dropped


def _copy_with_records_last(src: Path, dst: Path) -> None:
    """The same log with its VLM, embedding and memory records after every frame."""
    late = ("/doraemon/vlm", "/doraemon/embedding", "/doraemon/memory")
    with src.open("rb") as fin, dst.open("wb") as fout:
        reader = make_reader(fin)
        w = Writer(fout)
        w.start()
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        schema_ids, channel_ids, deferred = {}, {}, []
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = w.register_channel(channel.topic,
                                                             channel.message_encoding,
                                                             schema_ids[schema.id])
            if channel.topic in late:
                deferred.append((channel_ids[channel.id], msg))
                continue
            w.add_message(channel_ids[channel.id], msg.log_time, msg.data, msg.publish_time)
        for cid, msg in deferred:
            w.add_message(cid, msg.log_time, msg.data, msg.publish_time)
        w.finish()


def test_records_written_after_the_frames_replay_the_same(tmp_path):
    # Replay reads each log once, taking records in as it meets them: a log that holds
    # them elsewhere (another writer's order) must replay to the same report.
    moved = tmp_path / "moved.mcap"
    _copy_with_records_last(GOLDEN[0], moved)
    for kwargs in ({}, {"overrides": ["retrieval.top_k=4"], "keep_going": True}):
        a, b = replay_log(GOLDEN[0], **kwargs).to_dict(), replay_log(moved, **kwargs).to_dict()
        a.pop("log"), b.pop("log")
        assert a == b
    assert replay_log(moved).ok


def test_a_missing_cache_entry_names_step_role_and_key(tmp_path):
    broken = tmp_path / "broken.mcap"
    dropped = _copy_without_one_vlm_record(GOLDEN[0], broken, "exec")
    assert dropped
    report = replay_log(broken)
    assert not report.ok and report.first.step == 2
    text = report.first.describe()
    assert "exec" in text and dropped["key"][:16] in text and "no cached answer" in text


def test_resim_reproduces_a_log(tmp_path):
    from recorders.resim import resim

    new, result = resim(GOLDEN[0], tmp_path)
    with EpisodeLog(GOLDEN[0]) as a, EpisodeLog(new) as b:
        old_steps = [s.decision for s in a.steps()]
        new_steps = [s.decision for s in b.steps()]
        assert a.episode().success == b.episode().success == result.success
    assert new_steps == old_steps
    assert replay_log(new).ok
    res = cli("resim", str(GOLDEN[0]), "--out", str(tmp_path / "again"), "--set",
              "retrieval.w_sem=0.6")
    assert res.returncode == 1 and "cache miss" in res.stderr.lower()
    assert not list((tmp_path / "again").glob("*.mcap"))  # the unfinished output is removed


def test_resim_refuses_a_robot_log(tmp_path):
    robot = tmp_path / "robot.mcap"
    with LogWriter(robot, {"schema_version": "1.0", "source": "robot", "toolkit_version": "x"}):
        pass
    res = cli("resim", str(robot), "--out", str(tmp_path / "out"))
    assert res.returncode == 3 and "no house" in res.stderr


def test_spans():
    assert spans([18, 19, 20, 21, 30]) == "18-21, 30" and spans([]) == "none"


def test_whatif_on_a_log_that_spins_in_place(tmp_path, monkeypatch):
    """Flagged stuck at the first step where k consecutive windows reach the threshold."""
    from doraemon_replay.sim.env import NavEnv
    from tests.test_log import record

    turn = NavEnv.step
    # The world turns the robot in place whatever the agent decides: a log that spins.
    monkeypatch.setattr(NavEnv, "step", lambda self, action: turn(self, Action.move(0.0, 0.6)))
    path, _ = record(tmp_path, index=0, overrides=["sim.max_steps=20", "stop.consecutive_votes=99",
                                                    "ablation.nav_ensurance=false"])
    monkeypatch.undo()
    window, threshold = 10, 6.0
    for k in (2, 3, 4):
        report = whatif_log(path, ["ablation.nav_ensurance=true", f"stuck.window={window}",
                                   f"stuck.consecutive={k}", f"stuck.score_threshold={threshold}"])
        # By hand: windows of 10 poses exist from step 9 on; spinning scores 4 + 3 + 3 = 10 >= 6
        # every time, so the k-th window is at step 9 + k - 1; after the escape the detector
        # starts over from the current pose and needs `window` more poses.
        first = window - 1 + k - 1
        assert report.stuck_whatif[0] == first, (k, report.stuck_whatif)
        assert report.stuck_logged == []  # nav-ensurance was off when recording
        assert report.escapes_whatif[0] == first
    assert main(["whatif", str(path), "--set", "stuck.consecutive=2",
                 "--set", "ablation.nav_ensurance=true"]) == 0
