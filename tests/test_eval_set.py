"""``doraemon eval --set KEY=VALUE``: metric settings swept over existing logs, validated
like every ``--set``, each a column named by its key."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.errors import EXIT_USAGE
from doraemon_replay.log import schema as topics
from evaluators.logs import evaluate_row
from tests import log_surgery

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))
HOUSE3 = next(p for p in GOLDEN if p.name.startswith("house3_"))
HOUSE9 = next(p for p in GOLDEN if p.name.startswith("house9_"))


@pytest.fixture(scope="module")
def short_stop(tmp_path_factory) -> Path:
    """House 3's golden with its stop two steps short of the goal (about a metre away, the
    goal still in view): a stop the success radius decides."""
    base = log_surgery.load(HOUSE3)
    steps = [i for i in base.json_index if base.topic(i) == topics.STEP]
    last = json.loads(base.messages[steps[-1]].data)
    earlier = json.loads(base.messages[steps[-3]].data)
    last["pose"] = last["pose_after"] = earlier["pose"]
    return log_surgery.write(base, tmp_path_factory.mktemp("short") / HOUSE3.name,
                             {steps[-1]: json.dumps(last).encode()})


def _rows(capsys, logs: list[Path], *sets: str) -> list[dict]:
    flags = [f for s in sets for f in ("--set", s)]
    assert main(["eval", *map(str, logs), "--no-paper-aori", "--json", *flags]) == 0
    return json.loads(capsys.readouterr().out)


def test_the_success_radius_bounds_the_successes(short_stop, capsys):
    logs = [*GOLDEN, short_stop]
    default = _rows(capsys, logs)
    tight = _rows(capsys, logs, "success.distance=0.05")
    wide = _rows(capsys, logs, "success.distance=3.0")
    count = [sum(bool(r["success"]) for r in rows) for rows in (tight, default, wide)]
    assert count[0] <= count[1] <= count[2] and count[0] < count[2]
    assert {r["success.distance"] for r in tight} == {0.05}  # a column named by its key
    assert all(r["success.distance"] == 3.0 for r in wide)
    # the short stop, by default a failure the recorder logged as a success (rows are in
    # the order of the logs given)
    assert (default[-1]["success"], default[-1]["verdict_differs"]) == (False, True)
    assert (wide[-1]["success"], wide[-1]["success_logged"]) == (True, True)
    assert main(["eval", *map(str, logs), "--no-paper-aori", "--set", "success.distance=3.0",
                 "--by", "success.distance"]) == 0
    assert "success.distance" in capsys.readouterr().out


@pytest.mark.parametrize(("setting", "log", "value"), [
    ("success.distance=3.0", "short", lambda row, res: row["success"]),
    ("success.min_visible_pixels=5000", HOUSE3, lambda row, res: row["success"]),
    ("aori.grid=0.3", HOUSE9, lambda row, res: row["aori_paper"]),
    ("aori.explore_threshold=1", HOUSE9, lambda row, res: row["aori_paper"]),
    ("aori.position_grid=0.5", HOUSE9, lambda row, res: row["aori_position"]),
    ("aori.position_radius=1.5", HOUSE9, lambda row, res: row["aori_position"]),
    ("stuck.window=4", HOUSE9, lambda row, res: res["stuck"]["scores"]),
    ("stuck.score_threshold=3.0", HOUSE9, lambda row, res: row["stuck_steps"]),
    ("steps.delta_theta_deg=10", HOUSE9, lambda row, res: row["discrete_steps"]),
], ids=lambda v: v if isinstance(v, str) else "")
def test_each_metric_key_changes_its_metric(setting, log, value, short_stop):
    path = short_stop if log == "short" else log
    row, res, _ = evaluate_row(path)
    changed, res_changed, _ = evaluate_row(path, overrides=[setting])
    assert value(changed, res_changed) != value(row, res), setting
    key, _, raw = setting.partition("=")
    assert changed[key] == type(changed[key])(raw)


def test_eval_set_is_validated_and_takes_metric_keys_only(capsys):
    for bad, words in (("retrieval.top_k=3", "doraemon whatif"),
                       ("success.distance=-1", "outside its range"),
                       ("success.distanc=1", "did you mean success.distance")):
        assert main(["eval", str(HOUSE9), "--set", bad]) == EXIT_USAGE
        assert words in capsys.readouterr().err
