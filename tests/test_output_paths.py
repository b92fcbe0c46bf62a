"""Output paths in every verb: missing folders created, unwritable paths and full disks are
one input-error line (exit 3), nothing is replaced without --force, no verb writes over its
own input; plus the live recorder's last step and the smaller CLI failures of issue 14."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.doctor import check
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.types import Pose

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))
NAV2 = ROOT.parent.parent / "shared" / "data" / "ros2" / "nav2_turtlebot.mcap"


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "internal error" not in err, err
    return code, out, err


def test_missing_parent_folders_are_created_in_every_verb(tmp_path, capsys):
    deep = tmp_path / "a" / "b"
    assert _run(capsys, "eval", str(GOLDEN[1]), "--no-paper-aori", "--out",
                str(deep / "x.parquet"), "--csv", str(deep / "c" / "x.csv"))[0] == 0
    assert (deep / "x.parquet").exists() and (deep / "c" / "x.csv").exists()
    assert _run(capsys, "cache", "export", str(GOLDEN[1]), "--out",
                str(deep / "d" / "x.jsonl"))[0] == 0
    assert _run(capsys, "replay", str(GOLDEN[1]), "--report", str(deep / "e" / "r.json"))[0] \
        in (0, 1)
    assert json.loads((deep / "e" / "r.json").read_text())[0]["log"] == str(GOLDEN[1])
    cut = tmp_path / "cut.mcap"
    data = GOLDEN[1].read_bytes()
    cut.write_bytes(data[: len(data) * 3 // 4])
    assert _run(capsys, "doctor", str(cut), "--recover", str(deep / "f" / "x.mcap"))[0] == 0
    assert _run(capsys, "sweep", str(GOLDEN[1]), "--grid", "stuck.window=5", "--out",
                str(deep / "g" / "s.parquet"))[0] == 0
    # No partial file is ever left behind by a finished write.
    assert not list(tmp_path.rglob("*.partial"))


@pytest.mark.parametrize("target", ["/proc/doraemon-x/out", "/dev/full"])
def test_an_unwritable_output_is_an_input_error_in_every_verb(tmp_path, capsys, target):
    cut = tmp_path / "cut.mcap"
    data = GOLDEN[1].read_bytes()
    cut.write_bytes(data[: len(data) * 3 // 4])
    cases = [("eval", str(GOLDEN[1]), "--no-paper-aori", "--out", target),
             ("eval", str(GOLDEN[1]), "--no-paper-aori", "--csv", target),
             ("doctor", str(cut), "--recover", target),
             ("cache", "export", str(GOLDEN[1]), "--out", target),
             ("replay", str(GOLDEN[1]), "--report", target),
             ("sweep", str(GOLDEN[1]), "--grid", "stuck.window=5", "--out", target)]
    if target.startswith("/proc"):
        cases += [("record", "--house-seed", "3", "--out", target),
                  ("sim", "--house-seed", "3", "--out", target + ".png")]
    for argv in cases:
        code, _, err = _run(capsys, *argv, "--force") if argv[0] != "doctor" else \
            _run(capsys, *argv)
        assert code == 3, (argv, err)
        assert target in err and len(err.strip().splitlines()) == 1, (argv, err)


def test_a_full_disk_is_one_clear_line(tmp_path, capsys, monkeypatch):
    import pandas as pd

    def full(self, *a, **k):  # what the OS says when the disk fills during the write
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_parquet", full)
    out = tmp_path / "x.parquet"
    code, _, err = _run(capsys, "eval", str(GOLDEN[1]), "--no-paper-aori", "--out", str(out))
    assert code == 3 and "disk is full" in err and str(out) in err
    assert not out.exists() and not (tmp_path / "x.parquet.partial").exists()


def test_a_log_writer_that_hits_a_full_disk_says_so(tmp_path, monkeypatch):
    import doraemon_replay.log.writer as writer
    from doraemon_replay.errors import InputError
    from doraemon_replay.log.writer import LogWriter

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    w = LogWriter(tmp_path / "x.mcap", {"schema_version": "1.0"})
    monkeypatch.setattr(writer.os, "fsync", full)
    w.log(0, "hello")
    w.end_step()
    with pytest.raises(InputError, match="disk is full"):
        w.close()
    assert not (tmp_path / "x.mcap").exists()


def test_eval_plots_never_replace_figures_without_force(tmp_path, capsys):
    plots = tmp_path / "plots"
    assert _run(capsys, "eval", str(GOLDEN[1]), "--no-paper-aori", "--plots", str(plots))[0] == 0
    figures = sorted(plots.iterdir())
    assert [p.name for p in figures] == ["groups.png", f"series_{GOLDEN[1].stem}.png",
                                         f"trajectory_{GOLDEN[1].stem}.png"]
    before = {p.name: p.read_bytes() for p in figures}
    (plots / "groups.png").write_bytes(b"mine")
    code, _, err = _run(capsys, "eval", str(GOLDEN[1]), "--no-paper-aori", "--plots", str(plots))
    assert code == 3 and ".png exists" in err and "--force" in err
    assert (plots / "groups.png").read_bytes() == b"mine"
    assert _run(capsys, "eval", str(GOLDEN[1]), "--no-paper-aori", "--plots", str(plots),
                "--force")[0] == 0
    assert (plots / "groups.png").read_bytes() == before["groups.png"]
    assert sorted(p.name for p in plots.iterdir()) == sorted(before)  # no staging left


def test_no_verb_writes_over_its_own_input(tmp_path, capsys):
    log = tmp_path / "log.mcap"
    log.write_bytes(GOLDEN[1].read_bytes())
    before = log.read_bytes()
    for argv in (("eval", str(log), "--out", str(log)), ("eval", str(log), "--csv", str(log)),
                 ("cache", "export", str(log), "--out", str(log)),
                 ("replay", str(log), "--report", str(log)),
                 ("sweep", str(log), "--grid", "stuck.window=5", "--out", str(log)),
                 ("view", str(log), "--save", str(log)),
                 ("import-ros2", str(log), "--out", str(log))):
        code, _, err = _run(capsys, *argv, "--force")
        assert code == 3 and "input" in err, (argv, err)
    code, _, err = _run(capsys, "doctor", str(log), "--recover", str(log))
    assert code == 3
    assert log.read_bytes() == before


@pytest.mark.skipif(not NAV2.exists(), reason="the shared Nav2 bag is not on this machine")
def test_import_ros2_never_replaces_its_input_bag(tmp_path, capsys):
    bag = tmp_path / "bag.mcap"
    bag.write_bytes(NAV2.read_bytes())
    code, _, err = _run(capsys, "import-ros2", str(bag), "--out", str(bag), "--force")
    assert code == 3 and "input" in err
    assert bag.read_bytes() == NAV2.read_bytes()


def test_import_ros2_of_our_own_log_says_what_it_is(tmp_path, capsys):
    code, _, err = _run(capsys, "import-ros2", str(GOLDEN[1]), "--out", str(tmp_path / "x.mcap"))
    assert code == 3 and "already a doraemon-replay log" in err


def test_cache_import_refuses_a_record_that_is_not_an_object(tmp_path, capsys):
    good = tmp_path / "good.jsonl"
    assert _run(capsys, "cache", "export", str(GOLDEN[1]), "--out", str(good))[0] == 0
    lines = good.read_text().splitlines()
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join([lines[0], "[1, 2, 3]", *lines[1:]]) + "\n")
    code, _, err = _run(capsys, "cache", "import", str(bad), "--out", str(tmp_path / "m.jsonl"))
    assert code == 3 and "line 2" in err
    assert _run(capsys, "cache", "import", str(good), "--out", str(good), "--force")[0] == 3


def test_a_huge_house_seed_is_a_usage_error_not_a_crash(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["record", "--house-seed", str(2**70), "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "2**63" in capsys.readouterr().err


def test_the_same_log_twice_is_counted_once_and_said(tmp_path, capsys):
    code = main(["eval", *[str(GOLDEN[1])] * 5, "--no-paper-aori", "--json"])
    out, err = capsys.readouterr()
    assert code == 0 and len(json.loads(out)) == 1
    assert "given 5 times" in err


def test_errors_go_to_standard_error(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"nope")
    code, out, err = _run(capsys, "replay", str(junk))
    assert code == 3 and "junk.mcap" in err and "junk.mcap" not in out
    code, out, err = _run(capsys, "eval", str(GOLDEN[1]), str(junk), "--no-paper-aori")
    assert code == 0 and "skipped" in err and "junk" not in out


def test_record_without_mujoco_gl_renders_headless(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    env["PYTHONPATH"] = str(ROOT)
    res = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", "record",
                          "--house-seed", "3", "--max-steps", "1", "--out", str(tmp_path),
                          "--set", "sim.width=160", "--set", "sim.height=90"],
                         capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert len(list(tmp_path.glob("*.mcap"))) == 1


# -- the live recorder ------------------------------------------------------------------------
def _live(path: Path, **close: object) -> list[dict]:
    from recorders.live import LiveRecorder

    rec = LiveRecorder(path, task="chair", robot={"name": "test"})
    for k, x in enumerate([0.0, 1.0, 2.5]):
        rec.record_step(pose=Pose(x, 0.0, 0.0, 0.0), t_ns=k * 10**9)
    rec.close(**close)  # type: ignore[arg-type]
    with EpisodeLog(path) as log:
        return [*log.steps(), log.episode()]


def test_the_live_recorder_records_the_last_step_as_it_happened(tmp_path):
    *steps, episode = _live(tmp_path / "a.mcap", final_pose=Pose(5.1, 0.0, 0.0, 0.0), moved=2.6)
    assert [s.moved for s in steps] == [1.0, 1.5, 2.6]
    assert steps[-1].pose_after.x == 5.1
    assert episode.path_length == pytest.approx(5.1) and episode.final_pose.x == 5.1
    # Unreported, the last step's outcome is unknown: null, never a made-up 0 m.
    *steps, episode = _live(tmp_path / "b.mcap")
    assert steps[-1].pose_after is None and steps[-1].moved is None
    assert episode.path_length == pytest.approx(2.5)
    assert check(tmp_path / "b.mcap").status == "healthy"


def test_the_live_recorder_and_its_example_never_overwrite(tmp_path):
    from doraemon_replay.errors import InputError
    from recorders.live import LiveRecorder

    out = tmp_path / "run.mcap"
    out.write_bytes(b"a robot run that cannot be repeated")
    with pytest.raises(InputError, match="exists"):
        LiveRecorder(out, task="chair", robot={})
    env = {**os.environ, "MUJOCO_GL": "egl"}
    res = subprocess.run([sys.executable, str(ROOT / "examples" / "ros2_like_loop.py"), "--out",
                          str(out), "--steps", "2"], capture_output=True, text=True,
                         timeout=300, env=env)
    assert res.returncode == 3 and "exists" in res.stderr and "Traceback" not in res.stderr
    assert out.read_bytes() == b"a robot run that cannot be repeated"
