"""The record model (``doraemon_replay/log/records.py``): every record type round-trips
through JSON, the JSON Schema a new log carries is the one generated from the dataclasses,
older logs read through the same records, and a log from the live API replays strictly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader

from doraemon_replay.config import Config
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import (
    JSON_SCHEMAS,
    RECORD_TYPES,
    DecisionRecord,
    EmbeddingRecord,
    EpisodeRecord,
    GoatTask,
    Injected,
    MemoryRecord,
    Metadata,
    Node,
    PoseRecord,
    Record,
    StepRecord,
    SubgoalRecord,
    TimingRecord,
    TokenCounts,
    Tree,
    VlmRecord,
    decode,
    schema_bytes,
    step_record,
)
from doraemon_replay.log.schema import STEP
from doraemon_replay.log.validate import problem
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.types import Action, Decision, Pose, Task

ROOT = Path(__file__).resolve().parents[1]
GOLDENS = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))
GOLDENS_1_0 = sorted((ROOT / "fixtures" / "golden-1.0").glob("*.mcap"))
GOLDENS_1_3 = sorted((ROOT / "fixtures" / "golden-1.3").glob("*.mcap"))

POSE = {"x": 1.0, "y": -2.5, "z": 0.0, "yaw": 0.25}
NODE = {"id": 3, "x": 1.0, "y": 2.0, "yaw": 0.5, "step": 4, "neighbors": [1, 2],
        "caption": "a kitchen", "embedded_text": "a kitchen", "keywords": ["sink"],
        "target_likelihood": 0.25}
TREE = {"root": "r", "nodes": [{"id": "r", "level": 3, "children": ["a"], "label": "house",
                                "x": 0.0, "y": 0.0, "hull": [[0.0, 0.0], [1.0, 0.0]]},
                               {"id": "a", "level": 2, "children": None, "label": None,
                                "x": 1.0, "y": 1.0, "hull": None}]}


def _decision() -> Decision:
    return Decision(
        step=2, t_ns=4_000_000_000, pose=POSE, action=Action.move(0.5, 0.25), chosen=1,
        candidates=[{"id": 1, "kind": "free", "r": 0.5, "theta": 0.25, "r_free": 2.0,
                     "endpoint_xy": [1.0, 2.0], "endpoint_px": [10.0, 20.0], "explored": False}],
        vlm=[VlmRecord(role="exec", model="m", key="abc", prompt="p", answer="a",
                       source="standin", tokens=TokenCounts(input=1, output=1))],
        memory_added={**NODE, "embedding": [0.5, -0.25, 1.0]},
        rebuild=TREE, retrieval={"best": 0.5, "ranked": [{"id": "a", "score": 0.5}],
                                 "expanded": None, "failed": False},
        stuck={"eta": 0.1, "rho": None, "rho_infinite": True, "score": 0.3, "area_gain": 0.0,
               "flag": False},
        escape={"kind": "turn_around", "action": None},
        query={"text": "chair", "embedding": [0.25, 0.5, 0.75]}, stop_votes=[0, 1])


def samples() -> list[Record]:
    """One instance of every record type (with its optional fields set and unset)."""
    t_wc = np.arange(16, dtype=np.float64).reshape(4, 4)
    return [
        step_record(step=2, t_ns=4_000_000_000, pose=Pose(1.0, -2.5, 0.0, 0.25),
                    decision=_decision(), pose_after=Pose(1.5, -2.5, 0.0, 0.5), moved=0.5,
                    collided=False, t_world_camera=t_wc, visible_objects=[7, 9]),
        step_record(step=0, t_ns=0, pose=Pose(0.0, 0.0), subgoal=1),
        step_record(step=5, t_ns=10, pose=Pose(0.0, 0.0), stamp_ns=1_700_000_000_000_000_000),
        VlmRecord(role="exec", model="m", key="k", prompt="p", answer="a", source="standin",
                  tokens=TokenCounts(input=3, output=4), step=2, ordinal=1, images=["00ff"],
                  generation={"temperature": 0.0}, latency_ms=None, origin="standin",
                  injected=[Injected(kind="drop", detail="x")]),
        VlmRecord(role="caption", model="m", key="k", prompt="p", answer="a", source="live",
                  tokens=TokenCounts(input=0, output=0)),
        MemoryRecord(kind="node", step=4, node=msgspec.convert(NODE, Node)),
        MemoryRecord(kind="rebuild", step=4, tree=msgspec.convert(TREE, Tree)),
        EmbeddingRecord.of(-1, np.array([0.1, 0.2, 0.3], np.float32), "chair"),
        EpisodeRecord(steps=10, stop_reason="agent_stop", path_length=3.5, success=True,
                      spl=0.5, geodesic_distance=2.0, target="chair",
                      final_pose=PoseRecord(**POSE),
                      found_object=7, interrupted=False, house_seed=3, episode=1),
        EpisodeRecord(steps=10, stop_reason="completed", path_length=3.5, task_kind="goat",
                      subgoals=2, subgoals_succeeded=1, subgoal_success_rate=0.5, spl=0.25),
        SubgoalRecord(index=0, kind="image", goal="the red chair", start_step=0, end_step=4,
                      outcome="agent_stop", category="chair", object_ids=[7], steps=4,
                      start_pose=PoseRecord(**POSE), geodesic_distance=1.5, path_length=2.0, success=True,
                      spl=0.75, found_object=7),
        TimingRecord(step=3),
    ]


@pytest.mark.parametrize("record", samples(), ids=lambda rec: type(rec).__name__)
def test_every_record_type_round_trips_through_json(record: Record) -> None:
    data = json.loads(json.dumps(record.to_json(), allow_nan=False))
    again = type(record).from_json(data)
    assert again == record
    assert again.to_json() == data
    assert problem(record.TOPIC, data) is None, problem(record.TOPIC, data)


def test_every_record_type_has_a_sample_and_a_schema() -> None:
    assert {type(rec) for rec in samples()} == set(RECORD_TYPES.values())
    assert set(JSON_SCHEMAS) == set(RECORD_TYPES)


def test_the_generated_schema_accepts_the_records_and_refuses_what_validation_refuses() -> None:
    jsonschema = pytest.importorskip("jsonschema")
    for rec in samples():
        schema = JSON_SCHEMAS[rec.TOPIC]
        jsonschema.Draft202012Validator.check_schema(schema)
        jsonschema.validate(rec.to_json(), schema)
    bad_step = {**samples()[0].to_json(), "pose": {"x": 1.0}}
    assert problem(STEP, bad_step) is not None
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad_step, JSON_SCHEMAS[STEP])
    memory_without_node = {"kind": "node", "step": 1}
    assert problem("/doraemon/memory", memory_without_node) is not None
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(memory_without_node, JSON_SCHEMAS["/doraemon/memory"])


def test_metadata_round_trips_through_its_mcap_strings() -> None:
    config = Config()
    meta = Metadata.of(source="robot", config=config, task={"category": "chair",
                                                            "instruction": None},
                       robot={"name": "tb4"}, vlm={"backend": "standin", "model": "m"},
                       embedder="none", camera={"width": 4, "height": 3, "fx": 2.0, "fy": 2.0,
                                                "cx": 1.5, "cy": 1.0},
                       task_kind="goat", tasks=[{"index": 0, "kind": "category"}])
    meta = meta.with_(recovered="true", recovered_from="x.mcap")
    strings = meta.to_mcap()
    assert all(isinstance(v, str) for v in strings.values())
    assert strings["config"] == config.to_json()  # one encoding: sorted keys, compact
    again = Metadata.from_mcap(strings)
    assert again == meta
    assert Metadata.from_json(meta.to_json()) == meta
    assert again.logged_config() == config and again.task_of() is not None
    assert again.recovered and again.note("recovered_from") == "x.mcap"
    assert again.intrinsics() is not None and again.intrinsics().width == 4  # type: ignore[union-attr]
    assert Metadata.problems(Metadata.decode(strings)) == []


def test_a_new_log_carries_the_generated_schemas(tmp_path: Path) -> None:
    path = tmp_path / "new.mcap"
    meta = Metadata.of(source="robot", config=Config(), task={"category": "chair",
                                                               "instruction": None})
    with LogWriter(path, meta) as w:
        for rec in samples():
            w.record(0, rec)
        w.end_step()
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    carried = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()
               if ch.message_encoding == "json"}
    assert set(carried) == set(JSON_SCHEMAS)
    for topic, schema in carried.items():
        assert schema.encoding == "jsonschema"
        assert schema.data == schema_bytes(topic)
        assert json.loads(schema.data) == RECORD_TYPES[topic].json_schema()
        assert schema.name == RECORD_TYPES[topic].TITLE
    with EpisodeLog(path) as log:  # and the reader gives the records back
        read = [type(rec).from_json(m.data) for rec, m in zip(samples(), log.messages(
            list(JSON_SCHEMAS)), strict=True)]
        assert log.task is not None and log.task.category == "chair"
        assert log.seeds.house_seed is None and log.house is None
    assert read == samples()


@pytest.mark.parametrize("path", GOLDENS + GOLDENS_1_0 + GOLDENS_1_3,
                         ids=lambda p: f"{p.parent.name}/{p.name}")
def test_older_logs_read_through_the_records_unchanged(path: Path) -> None:
    with EpisodeLog(path) as log:
        assert log.meta.schema_version in ("1.0", "1.1", "1.2", "1.3", "1.4")
        assert log.house is not None and log.sim_episode is not None
        assert log.task is not None and log.seeds.house_seed is not None
        assert Metadata.from_mcap(log.raw_metadata).to_json() == log.meta.to_json()
        counts: dict[str, int] = {}
        with path.open("rb") as fh:
            raw = [(ch.topic, bytes(msg.data)) for _, ch, msg in make_reader(fh).iter_messages()
                   if ch.topic in RECORD_TYPES]
        for topic, data in raw:
            kind = RECORD_TYPES[topic]
            written = json.loads(data)
            rec = decode(topic, data)
            assert isinstance(rec, kind)
            out = rec.to_json()
            # Nothing read is lost or changed; a field an older shape lacks takes its default.
            assert {k: out.get(k) for k in written} == written, topic
            fields = {f.name: f for f in msgspec.structs.fields(kind)}
            defaults = {name: fields[name].default if fields[name].default is not
                        msgspec.NODEFAULT else fields[name].default_factory()
                        for name in set(out) - set(written)}
            assert {k: out[k] for k in defaults} == defaults, topic
            counts[topic] = counts.get(topic, 0) + 1
        assert counts[STEP] > 0 and log.episode_record() is not None


def _steps_of(path: Path) -> list[StepRecord]:
    with EpisodeLog(path) as log:
        return list(log.steps())


def test_a_live_recorder_log_replays_strictly(tmp_path: Path) -> None:
    """examples/ros2_like_loop.py (the live recorder API) writes a log that
    ``doraemon replay`` replays strictly: the retrieval query's embedding is logged."""
    out = tmp_path / "robot_run.mcap"
    env = {"MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1",
           "PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}
    rec = subprocess.run([sys.executable, str(ROOT / "examples" / "ros2_like_loop.py"),
                          "--out", str(out), "--steps", "6"], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=600)
    assert rec.returncode == 0, rec.stderr[-2000:]
    with EpisodeLog(out) as log:
        nodes = [e.node for e in log.records(EmbeddingRecord)]
        assert -1 in nodes  # the retrieval query, as the sim recorder writes it
        assert log.source == "robot" and log.episode_record() is not None
    steps = _steps_of(out)
    assert steps and all(s.decision is not None for s in steps)
    rep = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", "replay", str(out)],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert rep.returncode == 0, rep.stdout[-2000:] + rep.stderr[-2000:]
    assert "match" in rep.stdout


def test_a_goat_task_round_trips_and_holds_the_world_goal() -> None:
    from doraemon_replay.world.goals import IMAGE_INSTRUCTION, Goal

    goal = Goal("image", "chair", "goal image of chair #12", (12,), Pose(1.0, 2.0, 0.0, 0.5))
    perception = {"objects": [{"category": "chair", "pixels": 120}]}
    entry = GoatTask.of(3, goal, perception=perception)
    data = entry.to_json()
    # What the GOAT recorder writes: the goal's own fields, its index, its task, its perception.
    assert data == {"index": 3, **goal.to_dict(), "task": goal.task().to_dict(),
                    "goal_perception": perception}
    assert GoatTask.from_json(json.loads(json.dumps(data))) == entry
    assert entry.goal() == goal
    assert entry.agent_task() == Task("chair", IMAGE_INSTRUCTION) == goal.task()
    assert entry.instruction == IMAGE_INSTRUCTION
    assert GoatTask.problem(data) is None
    import jsonschema

    jsonschema.validate(data, GoatTask.json_schema())
    assert GoatTask.problem({"index": 0, "text": "chair"}) is not None  # no kind
    meta = Metadata(schema_version="1.2", toolkit_version="x", task_kind="goat",
                    tasks=[{"index": 0, "text": "chair"}])
    assert any("tasks" in p for p in Metadata.problems(meta.to_json()))


def test_a_goat_task_of_an_older_shape_reads_without_loss() -> None:
    """An entry an early 1.2 writer left short (no index, task, view or perception) and one
    with a key this version does not know: defaults fill in, nothing read is dropped."""
    short = {"kind": "category", "category": "bed", "text": "bed", "object_ids": [4, 7],
             "colour_hint": "blue"}
    entry = GoatTask.from_json(short)
    assert entry.index is None and entry.extra == {"colour_hint": "blue"}
    assert entry.agent_task() == Task("bed")  # no task: the category is what the agent is told
    assert entry.goal().object_ids == (4, 7)
    again = entry.to_json()
    assert {k: again[k] for k in short} == short
    assert {k for k in again if k not in short} == {"view", "task", "goal_perception"}
    assert all(again[k] is None for k in ("view", "task", "goal_perception"))
    meta = Metadata(schema_version="1.2", toolkit_version="x", task_kind="goat",
                    tasks=[short, "not an entry", {"text": "no kind"}])
    assert meta.goat_tasks() == [entry] and meta.is_goat


def test_goat_metadata_and_subgoal_records_are_read_typed_only() -> None:
    """The GOAT consumers read ``log.goat_tasks`` (GoatTask) and ``log.subgoal_records()``
    (SubgoalRecord); none picks a task entry, a subgoal record or the metadata apart as a dict
    (the step records, a hot path, stay dicts)."""
    import re

    by_hand = re.compile(r'(?<![\w.])(task|t|s|record|meta|ep)\.get\(|(?<![\w.])(meta|s|t)\[|'
                         r'\["meta"\]\[|\(episode or \{\}\)\.get\(')
    consumers = [ROOT / "doraemon_replay" / p for p in (
        "viz/goals.py", "replay/subgoals.py", "cli/demo.py", "cli/eval.py", "log/subgoals.py")]
    consumers += [ROOT / "evaluators" / p for p in ("subgoals.py", "logs.py")]
    for p in consumers:
        for n, line in enumerate(p.read_text().splitlines(), 1):
            assert not by_hand.search(line), f"{p.name}:{n} reads a record by hand: {line.strip()}"


def test_every_producer_writes_the_step_record_through_one_builder() -> None:
    """No producer builds the step, episode or metadata record as a dict of its own."""
    producers = [ROOT / "recorders" / n for n in ("mcap_recorder.py", "live.py", "goat_record.py",
                                                  "goat_runner.py", "ros2_import.py")]
    producers.append(ROOT / "doraemon_replay" / "replay" / "agent_pass.py")
    for p in producers:
        text = p.read_text()
        for needle in ('"pose_after":', '"final_pose":', '"schema_version":', '.json(',
                       '"kind": "node"', '.embedding('):
            assert needle not in text, f"{p.name} builds a record by hand ({needle})"


def test_a_step_record_keeps_the_decision_replay_compares() -> None:
    d = _decision()
    rec = step_record(step=d.step, t_ns=d.t_ns, pose=Pose.from_dict(d.pose), decision=d)
    assert rec.decision == msgspec.convert(d.as_logged(), DecisionRecord)
    assert rec.decision is not None and rec.decision.to_json()["vlm"] == ["abc"]
    assert rec.stuck is not None and rec.stuck.escape == "turn_around"
    assert rec.precision_mode is False and rec.action == rec.decision.action
    assert rec.action is not None and rec.action.to_json() == d.as_logged()["action"]
    assert rec.replace(subgoal=None).to_json().get("subgoal", "absent") == "absent"
    # The decision's own stuck signals hold no escape: the step reads its kind off the escape.
    assert "escape" not in rec.decision.to_json()["stuck"]


SUMMARY = ("action", "candidates", "chosen", "stop_votes", "precision_mode", "stuck",
           "retrieval")


def _as_1_3(rec: StepRecord) -> dict[str, object]:
    """``rec`` as formats 1.0-1.3 wrote it: the decision's summary beside it, a copy."""
    out = rec.to_json()
    out.update({name: None if getattr(rec, name) is None else
                msgspec.to_builtins(getattr(rec, name)) for name in SUMMARY})
    return out


def test_a_1_4_step_writes_the_decision_once_and_a_1_3_step_reads_the_same() -> None:
    d = _decision()
    rec = step_record(step=d.step, t_ns=d.t_ns, pose=Pose.from_dict(d.pose), decision=d)
    new = rec.to_json()
    assert not set(SUMMARY) & set(new), "a 1.4 step writes its decision's summary once"
    assert new["decision"]["action"] == d.as_logged()["action"]
    old = _as_1_3(rec)
    assert old["stuck"]["escape"] == "turn_around" and old["precision_mode"] is False
    for data in (new, old):  # either shape: the same values, the same types
        got = decode(STEP, json.dumps(data).encode())
        assert isinstance(got, StepRecord) and got.extra == {}
        assert [getattr(got, n) for n in SUMMARY] == [getattr(rec, n) for n in SUMMARY]
        assert got.to_json() == data  # an older step is written back as it was read
    # A 1.0 step (a robot log's too) may have no decision: its own keys are all there is.
    bare = {**old, "decision": None, "precision_mode": True}
    got = decode(STEP, json.dumps(bare).encode())
    assert isinstance(got, StepRecord) and got.decision is None and got.precision_mode is True
    assert got.action == rec.action and got.stuck is not None and got.stuck.escape == "turn_around"
    plain = step_record(step=0, t_ns=0, pose=Pose(0.0, 0.0))
    assert [getattr(plain, n) for n in SUMMARY] == [None] * len(SUMMARY)


def test_an_open_loop_step_keeps_its_own_action_beside_the_decision() -> None:
    """An agent pass over a robot's run: the robot did not act on the agent's decision, so
    the step keeps its own (no) action while its stuck signals and retrieval are the agent's."""
    d = _decision()
    decided = step_record(step=d.step, t_ns=d.t_ns, pose=Pose.from_dict(d.pose), decision=d)
    robot = step_record(step=d.step, t_ns=d.t_ns, pose=Pose.from_dict(d.pose))
    rec = robot.open_loop(decided.decision)
    assert rec.decision == decided.decision and rec.action is None and rec.chosen is None
    assert rec.candidates is None and rec.stop_votes is None and rec.precision_mode is None
    assert rec.stuck == decided.stuck and rec.retrieval == decided.retrieval
    data = rec.to_json()
    assert data["action"] is None and "stuck" not in data and "retrieval" not in data
    again = decode(STEP, json.dumps(data).encode())
    assert [getattr(again, n) for n in SUMMARY] == [getattr(rec, n) for n in SUMMARY]


def test_record_goat_from_the_cli_writes_a_log_that_replays(tmp_path: Path) -> None:
    """``record --task goat`` runs through the same job planner and executor flags as ObjectNav
    (it crashed without --workers before)."""
    from doraemon_replay.cli.main import main

    out = tmp_path / "goat"
    assert main(["record", "--house-seed", "9", "--episodes", "1", "--out", str(out),
                 "--task", "goat", "--subgoals", "2", "--set", "goat.max_steps=4",
                 "--set", "goat.max_steps_per_subgoal=2", "--set", "sim.width=160",
                 "--set", "sim.height=90"]) == 0
    (log_path,) = sorted(out.glob("house9_goat000_*.mcap"))
    with EpisodeLog(log_path) as log:
        assert log.is_goat and len(log.goat_tasks) == 2
        # The metadata's tasks read through GoatTask without loss, and hold the episode's goals.
        written = json.loads(log.raw_metadata["tasks"])
        assert [t.to_json() for t in log.goat_tasks] == written
        goat = log.goat_episode
        assert goat is not None
        assert [t.goal() for t in log.goat_tasks] == list(goat.subgoals)
        assert [t.agent_task() for t in log.goat_tasks] == [g.task() for g in goat.subgoals]
        assert [t.index for t in log.goat_tasks] == [0, 1]
        assert [s.index for s in log.subgoal_records()] == [0, 1]
        assert {s.subgoal for s in log.steps()} <= {0, 1}
        episode = log.episode_record()
        assert episode is not None and episode.task_kind == "goat" and episode.subgoals == 2
    assert main(["replay", str(log_path)]) == 0
