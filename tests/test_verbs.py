"""Replay's three verbs (replay, whatif, agent-pass) and their old spellings; the what-if's
series from the evaluators' measures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import PoseRecord, StepRecord
from doraemon_replay.replay.whatif import whatif_log
from evaluators.logs import evaluate_log, log_config
from evaluators.measures import EvalStep, FirstTargetVisible
from recorders.ros2_import import ImportOptions, import_bag
from tests.ros2_bags import write_image_bag

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


@pytest.fixture(scope="module")
def robot_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An imported robot run with images and no agent decisions."""
    d = tmp_path_factory.mktemp("robot")
    write_image_bag(d / "bag.mcap", seconds=4.0)
    import_bag(d / "bag.mcap", d / "run.mcap", ImportOptions(policy="image"))
    return d / "run.mcap"


def _notices(err: str) -> list[str]:
    return [line for line in err.splitlines() if "the old spelling goes in the next release" in line]


def test_whatif_is_its_own_verb_and_replay_set_still_works_with_a_notice(capsys):
    log = str(GOLDEN[0])
    assert main(["whatif", log, "--set", "retrieval.top_k=4"]) == 0
    new = capsys.readouterr()
    assert "retrieval top-1 changed on" in new.out and not _notices(new.err)
    assert main(["replay", log, "--set", "retrieval.top_k=4"]) == 0
    old = capsys.readouterr()
    assert old.out == new.out
    assert _notices(old.err) == ["note: 'doraemon replay --set' is now 'doraemon whatif LOG --set "
                                 "KEY=VALUE' (the old spelling goes in the next release)"]


def test_agent_pass_is_its_own_verb_and_replay_agent_pass_still_works_with_a_notice(
        robot_log, tmp_path, capsys):
    new = tmp_path / "new.mcap"
    assert main(["agent-pass", str(robot_log), "--task", "chair", "--out", str(new)]) == 0
    said = capsys.readouterr()
    assert f"-> {new}" in said.out and not _notices(said.err)
    old = tmp_path / "old.mcap"
    assert main(["replay", str(robot_log), "--agent-pass", "--task", "chair", "--out",
                 str(old)]) == 0
    said = capsys.readouterr()
    assert f"-> {old}" in said.out
    assert _notices(said.err) == ["note: 'doraemon replay --agent-pass' is now 'doraemon "
                                  "agent-pass LOG --out NEW' (the old spelling goes in the next "
                                  "release)"]
    with EpisodeLog(new) as a, EpisodeLog(old) as b:
        assert list(a.steps()) == list(b.steps())


def test_strict_replay_refuses_the_other_verbs_flags_in_one_line(capsys):
    log = str(GOLDEN[0])
    assert main(["replay", log, "--vlm", "standin"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'doraemon whatif'" in err[0]
    assert main(["whatif", log]) == 2  # a what-if without a change
    assert "--set" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["whatif", log, "--set", "stuck.window=5", "--vlm", "gemini"])
    assert exc.value.code == 2


def test_whatif_aoris_are_the_evaluators_measures_under_the_changed_config():
    log = GOLDEN[0]
    change = ["aori.position_radius=0.4", "aori.grid=0.25"]
    report = whatif_log(log, change)
    with EpisodeLog(log) as opened:
        cfg = apply_overrides(log_config(opened), change)
    res = evaluate_log(log, cfg)
    assert report.aori == {"aori_paper": res["aori_paper"], "aori_position": res["aori_position"]}
    assert report.aori != {k: evaluate_log(log)[k] for k in report.aori}  # the change shows


def test_a_robot_runs_whatif_is_the_stuck_measure_on_its_poses(robot_log):
    change = ["stuck.window=3", "stuck.score_threshold=0.5"]
    report = whatif_log(robot_log, change)
    with EpisodeLog(robot_log) as opened:
        cfg = apply_overrides(log_config(opened), change)
    res = evaluate_log(robot_log, cfg)
    assert report.steps == res["steps"] and report.stuck_whatif  # flagged with this change
    assert report.stuck_whatif == [i for i, f in enumerate(res["stuck"]["flags"]) if f]
    assert report.aori["aori_position"] == res["aori_position"]


def test_first_target_visible_uses_the_configured_pixel_count():
    seg = np.zeros((10, 10), np.int32)
    seg[:4, :10] = 7  # 40 pixels of goal 7
    step = EvalStep(StepRecord(step=0, t_ns=0, pose=PoseRecord(x=0.0, y=0.0, z=0.0, yaw=0.0)),
                    _segmentation=lambda: seg)

    def first(cfg: Config) -> int | None:
        m = FirstTargetVisible(cfg)
        m.reset(None, {"episode": {"goal_ids": [7]}})
        m.update(step, {})
        return m.result({})

    assert first(Config()) is None  # 40 < the default 50
    assert first(apply_overrides(Config(), ["success.min_visible_pixels=40"])) == 0


def test_every_verb_has_a_pasteable_example_and_a_readme_row():
    import importlib

    from doraemon_replay.cli.main import VERBS

    readme = (ROOT / "README.md").read_text()
    for verb, module in VERBS.items():
        doc = importlib.import_module(f"doraemon_replay.cli.{module}").__doc__ or ""
        example = doc[doc.index("Example:"):] if "Example:" in doc else ""
        assert f"    doraemon {verb} " in example, verb
        assert f"| `{verb}` |" in readme, verb
