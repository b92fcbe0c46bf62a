"""One recorder lifecycle for every task kind: ObjectNav and GOAT go through the same job, claim,
partial, abandon-on-failure and summary (``recorders/task.py``, ``recorders/sim_record.py``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.errors import ServiceError
from doraemon_replay.files.outputs import Holder, claim
from doraemon_replay.log.doctor import check, recover
from doraemon_replay.log.reader import EpisodeLog
from tests.test_atomic_outputs import _fail_with

SMALL = ["--house-seed", "9", "--episodes", "1", "--set", "sim.width=160", "--set",
         "sim.height=90"]
GOAT = ["--task", "goat", "--subgoals", "3", "--set", "goat.max_steps_per_subgoal=4",
        "--set", "goat.max_steps=12"]


@pytest.mark.parametrize("exc, code", [(ServiceError("the VLM is unreachable"), 4),
                                       (RuntimeError("a bug"), 70)])
def test_a_goat_record_failing_mid_episode_leaves_a_partial_that_a_rerun_records(
        tmp_path, monkeypatch, capsys, exc, code):
    """As ``test_a_failed_record_leaves_only_the_partial_and_a_rerun_records_it`` for ObjectNav
    (tests/test_atomic_outputs.py)."""
    out = tmp_path / "goat"
    record = ["record", *GOAT, *SMALL, "--out", str(out)]
    with monkeypatch.context() as m:
        _fail_with(m, exc, after=5)  # a few steps in: the failure is mid-episode
        assert main(record) == code
    assert list(out.glob("*.mcap")) == []
    [partial] = list(out.glob("house9_goat000_*.mcap.partial"))
    assert list(out.glob("*.claim")) == []  # the claim went with the failed run
    assert check(partial).status == "damaged"
    steps, lacks = recover(partial, tmp_path / "salvaged.mcap")
    assert steps >= 1 and lacks == ["episode record"]  # it failed with steps written
    capsys.readouterr()
    assert main(record) == 0
    assert "skip" not in capsys.readouterr().out
    [log] = list(out.glob("*.mcap"))
    assert log.name + ".partial" == partial.name and not partial.exists()
    assert check(log).status == "healthy"
    with EpisodeLog(log) as opened:
        assert opened.is_goat and [s.index for s in opened.subgoal_records()] == [0, 1, 2]


def test_a_goat_episode_claimed_by_a_live_run_is_skipped_and_named(tmp_path, capsys):
    from doraemon_replay.config import Config, apply_overrides
    from recorders.sim_record import RecordJob, Skipped, planned_path, record_episode

    out = tmp_path / "goat"
    out.mkdir()
    config = apply_overrides(Config(), ["sim.width=160", "sim.height=90"])
    job = RecordJob(9, 0, str(out), config.to_dict(), task="goat", subgoals=2)
    target = planned_path(job)
    assert target.name.startswith("house9_goat000_")
    mine = claim(target)
    assert not isinstance(mine, Holder)
    try:
        # This process holds the claim and is alive: the job leaves the episode to it.
        res = record_episode(job)
    finally:
        mine.release()
    assert isinstance(res, Skipped) and "being recorded by" in res.reason
    assert list(out.glob("*.mcap*")) == []


def test_both_task_kinds_print_their_summary_through_one_formatter(tmp_path, capsys):
    out = tmp_path / "logs"
    assert main(["record", "--max-steps", "2", *SMALL, "--out", str(out)]) == 0
    assert main(["record", "--task", "goat", "--subgoals", "2", "--set", "goat.max_steps=4",
                 "--timing", *SMALL, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "house 9 episode   0 " in printed and "steps= 2 max_steps" in printed
    assert "house 9 GOAT episode   0: SR " in printed
    assert printed.count("  subgoal ") == 2 and "(stand-in, not a VLM)" in printed
    # --timing is every kind's option now (a GOAT record ignored it before).
    [goat] = list(out.glob("house9_goat000_*.mcap"))
    with EpisodeLog(goat) as opened:
        assert sum(1 for _ in opened.messages(["/doraemon/timing"])) == 4


def test_the_cli_names_every_task_kind_the_recorder_has():
    from doraemon_replay.cli.record import TASKS
    from recorders.sim_record import TASK_KINDS

    assert tuple(TASK_KINDS) == TASKS
    assert all(kind.name == name for name, kind in TASK_KINDS.items())


def test_subgoals_without_goat_is_a_usage_error(tmp_path, capsys):
    assert main(["record", *SMALL, "--subgoals", "3", "--out", str(tmp_path / "x")]) == 2
    assert "--subgoals goes with --task goat" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_the_summary_survives_a_worker_path_swap():
    """A Ray worker writes into a temp folder; the summary's path is put back to the driver's."""
    from doraemon_replay.runtime.executor_ray import _restore
    from recorders.task import RecordSummary, SubgoalSummary

    sub = SubgoalSummary(0, "category", "bed", True, 0.5, 3, "agent_stop")
    res = RecordSummary("goat", 9, 0, "/tmp/w/out/house9_goat000.mcap", None, True, 0.5, 3, 1.0,
                        "completed", success_rate=1.0, subgoals=(sub,))
    back = _restore(res, {"/tmp/w/out": "/data/goat"})
    assert back.path == str(Path("/data/goat") / "house9_goat000.mcap")
    assert back.subgoals == (sub,) and back.lines()[1].startswith("  subgoal 0 category bed")


def test_no_import_circle_runs_through_the_record_verb_or_the_task_model():
    """``cli/record_goat`` sat in a circle with ``cli/record``; the verb is one module now."""
    grimp = pytest.importorskip("grimp")
    graph = grimp.build_graph("doraemon_replay", "recorders", "evaluators")
    assert "doraemon_replay.cli.record_goat" not in graph.modules
    mine = ["doraemon_replay.cli.record", "doraemon_replay.cli.demo", "recorders.task",
            "recorders.objectnav", "recorders.goat_record", "recorders.goat_runner",
            "recorders.sim_record", "recorders.runner", "recorders.mcap_recorder",
            "doraemon_replay.world.episodes", "doraemon_replay.world.goat"]
    circles = [(m, n) for m in mine for n in graph.find_modules_directly_imported_by(m)
               if n != m and graph.chain_exists(importer=n, imported=m)]
    assert circles == []
