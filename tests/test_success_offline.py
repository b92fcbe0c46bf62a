"""Success and SPL are judged again from the log, not read back: doctoring the recorder's
verdict in the episode and subgoal records of fresh ObjectNav and GOAT logs changes nothing
eval reports but its count of disagreements."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.log import schema as topics
from evaluators.logs import evaluate_row
from evaluators.subgoals import subgoal_rows
from tests import log_surgery

SMALL = ["sim.width=160", "sim.height=90"]
GOAT_SMALL = [*SMALL, "goat.max_steps_per_subgoal=10", "goat.max_steps=30"]


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> dict[str, Path]:
    from recorders.sim_record import RecordJob, record_new

    out = tmp_path_factory.mktemp("fresh")
    cfg = apply_overrides(Config(), SMALL)
    logs = {f"objectnav{i}": Path(record_new(RecordJob(5, i, str(out), cfg.to_dict())).path)
            for i in (1, 2)}
    goat = apply_overrides(Config(), GOAT_SMALL)
    # house 5's episode 1: two of its four subgoals succeed (a category and an image goal)
    logs["goat"] = Path(record_new(RecordJob(5, 1, str(out), goat.to_dict(), task="goat",
                                             subgoals=4)).path)
    return logs


def doctored(path: Path, target: Path) -> Path:
    """``path`` with every episode and subgoal record's success flipped and SPL set to 0.5."""
    base = log_surgery.load(path)
    changed = {}
    for i in base.json_index:
        if base.topic(i) in (topics.EPISODE, topics.SUBGOAL):
            rec = json.loads(base.messages[i].data)
            rec["success"] = not rec["success"] if rec.get("success") is not None else True
            rec["spl"] = 0.5
            if "subgoal_success_rate" in rec:
                rec["subgoal_success_rate"] = 0.0 if rec["subgoal_success_rate"] else 1.0
            changed[i] = json.dumps(rec).encode()
    assert changed
    return log_surgery.write(base, target, changed)


def test_doctored_verdicts_change_nothing_but_the_disagreement_count(fresh, tmp_path):
    successes = 0
    for name, path in fresh.items():
        bad = doctored(path, tmp_path / path.name)
        row, liar = evaluate_row(path)[0], evaluate_row(bad)[0]
        assert (liar["success"], liar["spl"]) == (row["success"], row["spl"]), name
        assert row["verdict_differs"] is False and liar["verdict_differs"] is True, name
        assert liar["success_logged"] != row["success_logged"] and liar["spl_logged"] == 0.5
        assert row["success_logged"] == row["success"] and row["spl_logged"] == row["spl"]
        subs, lies = subgoal_rows(path), subgoal_rows(bad)
        assert [(r["success"], r["spl"]) for r in lies] == [(r["success"], r["spl"]) for r in subs]
        assert all(r["verdict_differs"] is False for r in subs)
        assert all(r["verdict_differs"] is True for r in lies)
        successes += sum(bool(r["success"]) for r in subs)
    assert successes >= 2  # the rule judged real successes, not only failures
    goat = subgoal_rows(fresh["goat"])
    assert {r["kind"] for r in goat if r["success"]} >= {"image"}  # an instance goal's rule


def test_eval_counts_the_disagreements(fresh, tmp_path, capsys):
    from doraemon_replay.cli.main import main

    paths = [str(doctored(p, tmp_path / p.name)) for p in fresh.values()]
    table = tmp_path / "subgoals.parquet"
    assert main(["eval", *map(str, fresh.values()), *paths, "--subgoals", str(table)]) == 0
    out = capsys.readouterr().out
    assert "warning: 3 of 6 episodes: the recorder's logged success/SPL differs" in out
    import pandas as pd

    subs = pd.read_parquet(table)
    n = int(subs["verdict_differs"].sum())
    assert n == len(subs) // 2
    assert f"warning: {n} of {len(subs)} subgoals" in out


def test_a_robot_log_without_a_goal_keeps_null():
    from doraemon_replay.log.records import StepRecord
    from evaluators.measures import PathLength, Spl, Success, evaluate_episode

    step = StepRecord.from_json({
        "step": 0, "t_ns": 0, "pose": {"x": 0.0, "y": 0.0, "z": 0.0, "yaw": 0.0},
        "moved": 1.0, "action": {"type": "stop", "r": 0.0, "theta": 0.0}})
    res = evaluate_episode([step], None, measures=(PathLength, Success, Spl),
                           context={"source": "robot"})
    assert res["success"] is None and res["spl"] is None
    assert res["success_detail"]["recomputed"] is False
