"""GOAT: goals of three kinds, lifelong episodes, per-subgoal success and SPL, logs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.types import OBJECTNAV_CATEGORIES
from doraemon_replay.world.generator import generate_house
from doraemon_replay.world.goals import language_goal, resolve
from doraemon_replay.world.spec import HouseSpec


def test_every_language_goal_over_50_houses_names_one_instance():
    made = 0
    for seed in range(200, 250):
        spec = generate_house(seed)
        rng = np.random.default_rng(seed)
        for obj in spec.objects:
            if obj.category not in OBJECTNAV_CATEGORIES:
                continue
            goal = language_goal(spec, obj, rng)
            if goal is None:
                continue
            made += 1
            # Read back from the text alone: exactly this instance fits it in its house.
            assert resolve(spec, goal.text) == [obj.id], (seed, goal.text)
    assert made > 300


def test_instance_colours_vary_and_layouts_do_not_move():
    spec = generate_house(7)
    chairs = {o.color_name for s in range(20) for o in generate_house(s).objects_of("chair")}
    assert len(chairs) >= 3
    assert all(o.color_name for o in spec.objects)
    # An older spec (no colour names) still loads and its words come from its colours.
    data = spec.to_dict()
    for o in data["objects"]:
        o.pop("color_name")
    old = HouseSpec.from_dict(data)
    assert old.objects[0].color_name is None
    assert [(o.x, o.y, o.yaw, o.size) for o in old.objects] == \
        [(o.x, o.y, o.yaw, o.size) for o in spec.objects]


# -- success: an instance goal only at that instance ------------------------------------------

def test_instance_goal_stopped_at_another_instance_of_its_category_fails(small_config):
    from doraemon_replay.sim.env import NavEnv
    from doraemon_replay.types import Action
    from doraemon_replay.world.episodes import Episode
    from doraemon_replay.world.goals import Goal, image_view

    checked = 0
    for seed in (3, 5, 9, 12, 14):
        env = NavEnv(generate_house(seed), small_config)
        try:
            world = env.world
            for cat in OBJECTNAV_CATEGORIES:
                objs = [o for o in env.spec.objects_of(cat) if world.viewpoints(o.id).any()]
                if len(objs) < 2:
                    continue
                a, b = objs[0], objs[1]
                view = image_view(world, b, np.random.default_rng(0))
                if view is None:
                    continue
                # Far from every viewpoint of a: only b can be the one found here.
                if world.distance_to_objects(view.x, view.y, (a.id,))[0] <= 0.5:
                    continue
                outcomes = {}
                for name, ids in (("category", tuple(o.id for o in objs)), ("instance", (a.id,))):
                    ep = Episode(seed, 0, 1, view, Goal("language", cat, "x", ids).task(), ids, 1.0)
                    env.reset(options={"episode": ep})
                    _, _, done, _, info = env.step(Action.stop())
                    assert done
                    outcomes[name] = (info["success"], info["found_object"])
                if outcomes["category"] != (True, b.id):
                    continue  # b not visible enough from this view: try another pair
                assert outcomes["instance"] == (False, None)
                checked += 1
        finally:
            env.close()
    assert checked >= 2


# -- a recorded GOAT episode -------------------------------------------------------------------

GOAT_SMALL = ["sim.width=160", "sim.height=90", "goat.max_steps_per_subgoal=10",
              "goat.max_steps=30"]


@pytest.fixture(scope="module")
def goat_log(tmp_path_factory):
    from doraemon_replay.config import Config, apply_overrides
    from recorders.sim_record import RecordJob, record_new

    out = tmp_path_factory.mktemp("goat")
    config = apply_overrides(Config(), GOAT_SMALL)
    res = record_new(RecordJob(9, 0, str(out), config.to_dict(), task="goat", subgoals=4))
    return Path(res.path), res


def test_goat_log_names_its_subgoals_everywhere(goat_log):
    from doraemon_replay.log import schema as topics
    from doraemon_replay.log.doctor import check
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.log.subgoals import is_goat, log_tasks, subgoal_records

    path, res = goat_log
    assert path.name.startswith("house9_goat000_seed")
    with EpisodeLog(path) as log:
        assert is_goat(log)
        tasks = [t.to_json() for t in log_tasks(log)]
        kinds = [t["kind"] for t in tasks]
        assert len(tasks) == 4 and set(kinds[:3]) == {"category", "language", "image"}
        subs = [s.to_json() for s in subgoal_records(log)]
        steps = [s.to_json() for s in log.steps()]
        images = list(log.messages([topics.SUBGOAL_IMAGE]))
        episode = log.episode().to_json()  # type: ignore[union-attr]
    assert [s["index"] for s in subs] == [0, 1, 2, 3]
    assert [s["kind"] for s in subs] == kinds
    assert len(images) == kinds.count("image")
    assert all(im.data.encoding == "rgb8" for im in images)  # format 1.3: raw, lossless
    # Each step carries its subgoal; the subgoals' step ranges tile the episode.
    for s in subs:
        assert all(st["subgoal"] == s["index"] for st in steps[s["start_step"]:s["end_step"]])
        assert s["steps"] <= 10
    assert subs[-1]["end_step"] == len(steps) == res.steps <= 30
    for s in subs:
        assert s["spl"] == (0.0 if not s["success"] else pytest.approx(
            s["geodesic_distance"] / max(s["geodesic_distance"], s["path_length"])))
    assert episode["task_kind"] == "goat" and episode["subgoals"] == 4
    assert episode["subgoal_success_rate"] == pytest.approx(np.mean([s["success"] for s in subs]))
    assert check(path).status == "healthy"


def test_goat_log_replays_strictly(goat_log):
    from doraemon_replay.replay.strict import replay_log

    report = replay_log(goat_log[0])
    assert report.ok, report.first and report.first.describe()
    assert report.steps == goat_log[1].steps


def test_memory_persists_across_subgoals(goat_log):
    from doraemon_replay.log import schema as topics
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.log.subgoals import subgoal_records

    with EpisodeLog(goat_log[0]) as log:
        subs = [s.to_json() for s in subgoal_records(log)]
        nodes = {f"L3:{m.data['node']['id']}": m.data["step"] for m in log.messages([topics.MEMORY])
                 if m.data.get("kind") == "node"}
        steps = list(log.steps())
    later = [s for s in subs[1:] if s["steps"]]
    assert later
    earlier_hits = 0
    for s in later:
        for st in steps[s["start_step"]:s["end_step"]]:
            ranked = (st.retrieval.ranked if st.retrieval else None) or []
            earlier_hits += sum(1 for r in ranked if nodes.get(r.id, 10**9) < s["start_step"])
    # A later subgoal's retrieval returns nodes recorded during an earlier one.
    assert earlier_hits > 0
    # The map kept growing: node ids never restart at a subgoal.
    ids = [int(k.split(":")[1]) for k in nodes]
    assert ids == list(range(len(ids)))


def test_subgoal_table_has_goat_rows_and_objectnav_logs_give_one_category_row(goat_log):
    from evaluators.subgoals import SUBGOAL_COLUMNS, kind_summary, subgoal_table

    golden = sorted((Path(__file__).parents[1] / "fixtures" / "golden-1.0").glob("*.mcap"))
    table = subgoal_table([goat_log[0], *golden])
    assert list(table.columns) == list(SUBGOAL_COLUMNS)
    goat = table[table["log"] == goat_log[0].name]
    assert list(goat["subgoal"]) == [0, 1, 2, 3]
    old = table[table["log"] != goat_log[0].name]
    assert len(old) == len(golden) and set(old["kind"]) == {"category"}
    assert old["success"].notna().all()
    summary = kind_summary(table)
    assert {"category", "language", "image", "all"} <= set(summary["kind"])
    assert summary.set_index("kind").loc["all", "subgoals"] == len(table)


def test_agent_next_subgoal_keeps_the_map_and_resets_the_rest():
    from doraemon_replay.agent.core import Agent
    from doraemon_replay.config import Config
    from doraemon_replay.types import Task
    from doraemon_replay.vlm.cache import CachedVlm
    from doraemon_replay.vlm.standin import StandinVlm

    backend = StandinVlm()
    agent = Agent(Config(), CachedVlm(backend, mode="record"), _HashEmbedder(),
                  model=backend.model)
    agent.reset(Task("chair"), seed=1)
    topo, votes = agent.topo, agent.votes
    agent.votes.append(1)
    agent.precision = {"active": True, "trigger": "first_vote"}
    agent.next_subgoal(Task("bed", "the blue bed in the bedroom"))
    assert agent.topo is topo and agent.subgoal == 1
    assert agent.votes == [] and agent.votes is not votes
    assert agent.precision["active"] is False and agent.graph is None
    assert agent.query_embedding is None and agent.stuck is not None


class _HashEmbedder:
    name = "hash"
    dim = 8

    def embed(self, text: str) -> np.ndarray:
        v = np.frombuffer(text.encode().ljust(8, b" ")[:8], np.uint8).astype(np.float32)
        return v / np.linalg.norm(v)


def test_live_recorder_takes_a_subgoal_sequence(tmp_path):
    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.log.subgoals import is_goat, subgoal_records
    from doraemon_replay.types import Pose
    from evaluators.subgoals import subgoal_rows
    from recorders.live import LiveRecorder

    path = tmp_path / "live.mcap"
    goals = [{"kind": "category", "text": "chair", "category": "chair"},
             {"kind": "image", "text": "the object shown in the goal image"}]
    with LiveRecorder(path, task="chair", robot={"name": "test"}, subgoals=goals) as rec:
        rec.start_subgoal(0)
        for i in range(3):
            rec.record_step(pose=Pose(float(i), 0.0), t_ns=i * 10**9)
        rec.end_subgoal(success=True)
        rec.start_subgoal(1, image=np.zeros((4, 6, 3), np.uint8))
        for i in range(3, 5):
            rec.record_step(pose=Pose(float(i), 0.0), t_ns=i * 10**9)
    with EpisodeLog(path) as log:
        assert is_goat(log)
        subs = [s.to_json() for s in subgoal_records(log)]
        steps = [s.to_json() for s in log.steps()]
    assert [s["steps"] for s in subs] == [3, 2]
    assert [st["subgoal"] for st in steps] == [0, 0, 0, 1, 1]
    # Each subgoal's path holds its own moves: 0->1->2->3 for the first, 3->4 for the second.
    assert [s["path_length"] for s in subs] == [3.0, 1.0]
    rows = subgoal_rows(path)
    assert [r["kind"] for r in rows] == ["category", "image"] and rows[0]["success"] is True


def test_cli_eval_subgoals_what_if_and_sim_goals(goat_log, tmp_path, capsys):
    import pandas as pd

    from doraemon_replay.cli.main import main
    from doraemon_replay.replay.whatif import whatif_log

    golden = sorted((Path(__file__).parents[1] / "fixtures" / "golden-1.0").glob("*.mcap"))
    table = tmp_path / "subgoals.parquet"
    assert main(["eval", str(goat_log[0]), *map(str, golden), "--subgoals", str(table),
                 "--no-paper-aori"]) == 0
    out = capsys.readouterr().out
    assert "per goal kind" in out and "per subgoal index" in out
    rows = pd.read_parquet(table)
    assert len(rows) == 4 + len(golden)
    assert set(rows["kind"]) == {"category", "language", "image"}
    report = whatif_log(goat_log[0], ["retrieval.top_k=4"], vlm="standin")
    assert report.steps == goat_log[1].steps
    assert main(["sim", "--house-seed", "9", "--out", str(tmp_path / "h.png"), "--goals",
                 "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    kinds = {g["kind"] for g in info["goals"]}
    assert kinds == {"category", "language", "image"}
    assert all(g["view"] is not None for g in info["goals"] if g["kind"] == "image")
