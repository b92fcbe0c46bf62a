"""`doraemon record` used the way a user would, one test per finding that was fixed: the flags
of one task kind given to the other, a re-run into the same folder, an interrupted run."""

from __future__ import annotations

from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.config import Config
from doraemon_replay.log.reader import EpisodeLog
from tests.test_atomic_outputs import _fail_with

SMALL = ["--house-seed", "9", "--episodes", "1", "--set", "sim.width=64", "--set",
         "sim.height=48"]
GOAT = ["record", "--task", "goat", *SMALL, "--set", "goat.max_steps_per_subgoal=1"]


def _config(log: Path) -> Config:
    with EpisodeLog(log) as opened:
        return opened.config


def test_a_goat_log_of_another_subgoal_count_is_not_taken_for_the_existing_one(tmp_path, capsys):
    """--subgoals 2 into a folder holding the --subgoals 1 log was skipped as "it exists" (and
    --force overwrote it): the count was in neither the log's name nor its config."""
    out = tmp_path / "goat"
    assert main([*GOAT, "--subgoals", "1", "--out", str(out)]) == 0
    assert main([*GOAT, "--subgoals", "2", "--out", str(out)]) == 0
    assert "skip" not in capsys.readouterr().out
    logs = sorted(out.glob("house9_goat000_*.mcap"))
    assert len(logs) == 2
    counts = []
    for log in logs:
        with EpisodeLog(log) as opened:
            counts.append((len(opened.goat_tasks), opened.config.goat.subgoals))
    assert sorted(counts) == [(1, 1), (2, 2)]  # the config says what the episode holds


def test_max_steps_bounds_a_goat_episode(tmp_path, capsys):
    """--max-steps ("steps per episode") set sim.max_steps, which a GOAT episode never reads:
    --max-steps 2 recorded 40 steps per subgoal."""
    out = tmp_path / "goat"
    assert main(["record", "--task", "goat", *SMALL, "--subgoals", "2", "--max-steps", "2",
                 "--out", str(out)]) == 0
    assert " steps= 2 " in capsys.readouterr().out
    [log] = list(out.glob("house9_goat000_*.mcap"))
    assert _config(log).goat.max_steps == 2
    with EpisodeLog(log) as opened:
        assert opened.episode().steps == 2


def test_the_help_example_keeps_its_line_continuation(capsys):
    """The --grid example's trailing backslash joined its two lines in --help, so the pasted
    command ran with a run of spaces and no line break."""
    with pytest.raises(SystemExit):
        main(["record", "--help"])
    lines = capsys.readouterr().out.splitlines()
    at = next(i for i, line in enumerate(lines) if "--out ablation/" in line)
    assert lines[at].endswith("--out ablation/ \\")
    assert lines[at + 1].strip().startswith("--grid ablation.dorsal_stream=true,false")


def test_a_failed_episode_is_named_by_its_house_too(tmp_path, monkeypatch, capsys):
    """With --house-seeds every house has an episode 0; the error line said only "episode 0"."""
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    argv = ["record", "--house-seeds", "9,11", "--set", "sim.width=64", "--set",
            "sim.height=48", "--vlm", "gemini", "--out", str(tmp_path / "x")]
    assert main(argv) == 2
    got = capsys.readouterr()
    assert "house 9 episode 0: error: " in got.out and "house 11 episode 0: error: " in got.out
    assert "2 of 2 episodes failed; first, house 9 episode 0: " in got.err


def test_a_goat_summary_writes_spl_as_its_subgoal_lines_and_objectnav_do():
    """The GOAT head said "SPL 44.2%" above subgoal rows saying "spl=0.88", and the ObjectNav
    line says "spl=0.00": one spelling, and the head counts the subgoals reached."""
    from recorders.task import RecordSummary, SubgoalSummary

    subs = (SubgoalSummary(0, "category", "bed", True, 0.75, 3, "agent_stop"),
            SubgoalSummary(1, "image", "plant", False, 0.0, 4, "max_steps"))
    goat = RecordSummary("goat", 9, 0, "g.mcap", None, False, 0.375, 7, 2.0, "completed",
                         success_rate=0.5, subgoals=subs)
    head, *rows = goat.lines()
    assert head.startswith("house 9 GOAT episode   0: SR 50% (1/2) spl=0.38 steps= 7 ")
    assert "spl=0.75" in rows[0]
    nav = RecordSummary("objectnav", 9, 0, "o.mcap", "bed", True, 0.375, 7, 2.0, "agent_stop")
    assert "spl=0.38 steps= 7 " in nav.lines()[0]


def test_an_interrupted_goat_record_says_where_the_episode_was_kept(tmp_path, monkeypatch,
                                                                     capsys):
    """Ctrl-C printed only "doraemon record: interrupted": not that the episode was kept, under
    which name, or that a re-run records it again."""
    out = tmp_path / "goat"
    _fail_with(monkeypatch, KeyboardInterrupt(), after=3)
    assert main([*GOAT, "--subgoals", "2", "--out", str(out)]) == 130
    [kept] = list(out.glob("*.interrupted.mcap"))
    err = capsys.readouterr().err
    assert f"kept the interrupted episode as {kept}" in err
    assert "re-run this command to record it again" in err
    assert err.rstrip().endswith("doraemon record: interrupted")


def test_an_episode_index_beyond_int64_is_refused_before_recording(tmp_path, capsys):
    """--first-episode 2**63-1 --episodes 2 recorded index 2**63, a log that doctor calls
    damaged and eval and replay cannot read."""
    out = tmp_path / "x"
    assert main(["record", "--house-seed", "9", "--first-episode", str(2**63 - 1), "--episodes",
                 "2", "--max-steps", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"reaches episode index {2**63}" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize("flag", ["--set", "--grid"])
def test_a_goat_setting_without_task_goat_is_a_usage_error(tmp_path, capsys, flag):
    """--grid goat.subgoals=1,2 without --task goat recorded the same ObjectNav episode twice,
    under two _cfg<digest> names; --set goat.* renamed it."""
    out = tmp_path / "x"
    value = "goat.subgoals=1,2" if flag == "--grid" else "goat.subgoals=2"
    assert main(["record", *SMALL, "--max-steps", "1", flag, value, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{flag} goat.subgoals is a GOAT setting" in err and "--task goat" in err
    assert not out.exists()


@pytest.mark.parametrize("argv, said", [
    (["--task", "goat", "--subgoals", "4", "--grid", "goat.subgoals=2,3"],
     "--subgoals and --grid goat.subgoals set the same value"),
    (["--task", "goat", "--subgoals", "4", "--set", "goat.subgoals=2"],
     "--subgoals and --set goat.subgoals set the same value"),
    (["--max-steps", "3", "--grid", "sim.max_steps=5,6"],
     "--max-steps and --grid sim.max_steps set the same value"),
])
def test_a_flag_and_a_setting_of_the_same_key_is_a_usage_error(tmp_path, capsys, argv, said):
    """--subgoals 4 --grid goat.subgoals=2,3 recorded 2 and 3 subgoals (the flag dropped without
    a word); --subgoals 4 --set goat.subgoals=2 dropped the --set."""
    out = tmp_path / "x"
    assert main(["record", *SMALL, *argv, "--out", str(out)]) == 2
    assert said in capsys.readouterr().err
    assert not out.exists()
