"""The ROS 2 importer against hostile bags and option values (issue 30, findings 11, 13, 15,
16): never exit 70, never a hang, never a log the toolkit rejects."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.doctor import check
from doraemon_replay.log.reader import EpisodeLog
from tests.ros2_bags import write_mcap
from tests.ros2_db3 import Event, odometry_scene, write_db3


def _odometry(edit=None, *, seconds: float = 2.0) -> list[Event]:
    events, _ = odometry_scene(seconds=seconds, rate=10)
    for i, (_, _, _, msg) in enumerate(events):
        if edit is not None:
            edit(i, msg["pose"]["pose"]["position"], msg)
    return events


def _bag(tmp_path: Path, events: list[Event], form: str) -> Path:
    """The events as an MCAP file, an MCAP bag folder, a .db3 folder or a bare .db3."""
    if form == "mcap":
        write_mcap(tmp_path / "bag.mcap", events)
        return tmp_path / "bag.mcap"
    if form == "mcap-folder":
        (tmp_path / "mbag").mkdir()
        write_mcap(tmp_path / "mbag" / "mbag_0.mcap", events)
        return tmp_path / "mbag"
    return write_db3(tmp_path / "dbag", events, bare=form == "db3-file")


FORMS = ["mcap", "mcap-folder", "db3-folder", "db3-file"]


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_odometry_is_skipped_counted_and_the_log_reads(tmp_path, capsys, form, bad):
    def edit(i: int, position: dict, msg: dict) -> None:
        if i in (3, 7):
            position["x"] = bad
        if i == 11:
            msg["pose"]["pose"]["orientation"]["w"] = bad

    bag = _bag(tmp_path, _odometry(edit), form)
    out = tmp_path / "out.mcap"
    capsys.readouterr()
    assert main(["import-ros2", str(bag), "--out", str(out), "--goal", "1,1"]) == 0
    said = capsys.readouterr().out
    assert "3 poses out of range" in said
    with EpisodeLog(out) as log:
        assert log.metadata["provenance"]["skipped"]["poses_out_of_range"] == 3
        assert sum(1 for _ in log.steps()) >= 2
    assert check(out).status == "healthy"
    assert main(["eval", str(out)]) == 0


@pytest.mark.parametrize("form", ["mcap", "db3-file"])
def test_coordinates_near_1e300_are_refused_naming_the_topic_and_time(tmp_path, capsys, form):
    bag = _bag(tmp_path, _odometry(lambda i, p, m: p.update(x=1e300 + i)), form)
    out = tmp_path / "out.mcap"
    capsys.readouterr()
    assert main(["import-ros2", str(bag), "--out", str(out)]) == 3
    line = _one_line(capsys)
    assert "/odom at t=" in line and "out of range" in line
    assert not out.exists() and not list(tmp_path.glob("*.partial"))


def test_a_path_longer_than_a_log_holds_is_refused_and_nothing_is_left(tmp_path, capsys):
    # In range pose by pose, but 990 km back and forth ten times a second: no robot's path.
    bag = _bag(tmp_path, _odometry(lambda i, p, m: p.update(x=9.9e5 * (-1) ** i)), "mcap")
    out = tmp_path / "out.mcap"
    capsys.readouterr()
    assert main(["import-ros2", str(bag), "--out", str(out)]) == 3
    line = _one_line(capsys)
    assert "/odom" in line and "the log was not written" in line
    assert not out.exists() and not list(tmp_path.glob("*.partial"))


def test_a_time_span_of_decades_is_refused_not_stepped_through(tmp_path, capsys):
    def edit(i: int, position: dict, msg: dict) -> None:
        if i == 5:
            msg["header"]["stamp"] = {"sec": 2**31 - 1, "nanosec": 0}

    bag = _bag(tmp_path, _odometry(edit), "mcap")
    capsys.readouterr()
    start = time.monotonic()
    assert main(["import-ros2", str(bag), "--out", str(tmp_path / "o.mcap")]) == 3
    assert time.monotonic() - start < 10
    assert "--every-seconds" in _one_line(capsys)
    # --every-meters steps by the poses: the same bag imports.
    assert main(["import-ros2", str(bag), "--out", str(tmp_path / "m.mcap"),
                 "--every-meters", "0.5"]) == 0
    assert check(tmp_path / "m.mcap").status == "healthy"


@pytest.mark.parametrize("flags", [
    ["--goal", "inf,0"], ["--goal", "1e309,0"], ["--goal", "nan,nan"], ["--goal", "1e7,0"],
    ["--goal", "1,2,3"], ["--goal", ""], ["--goal-radius", "nan"], ["--goal-radius", "0"],
    ["--every-seconds", "nan"], ["--every-seconds", "inf"], ["--every-seconds", "1e-9"],
    ["--every-seconds", "-1"], ["--every-meters", "nan"], ["--every-meters", "0"],
    ["--every-radians", "nan"], ["--every-radians", "100"],
], ids=lambda f: " ".join(f))
def test_numeric_options_are_validated_as_usage_errors(tmp_path, capsys, flags):
    bag = _bag(tmp_path, _odometry(), "mcap")
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:  # argparse's own, or the verb's UsageError below
        code = main(["import-ros2", str(bag), "--out", str(tmp_path / "o.mcap"), *flags])
        raise SystemExit(code)
    assert exc.value.code == 2
    assert "Traceback" not in capsys.readouterr().err
    assert not (tmp_path / "o.mcap").exists()


@pytest.mark.parametrize("argv", [
    ["replay", "LOG", "--tolerance", "nan"], ["replay", "LOG", "--tolerance", "inf"],
    ["sweep", "LOG", "--out", "OUT", "--grid", "retrieval.top_k=4,8",
     "--grid", "retrieval.top_k=12"],
    ["sweep", "LOG", "--out", "OUT", "--grid", "retrieval.top_k=4,4"],
    ["replay", "LOG", "--executor", "ray", "--ray-address", ""],
    ["replay", "LOG", "--executor", "ray", "--ray-address", "127.0.0.1:1:2"],
    ["replay", "LOG", "--executor", "ray", "--ray-address", "host:0"],
    ["record", "--house-seed", "3", "--out", "OUT", "--grid", "retrieval.top_k=4",
     "--grid", "retrieval.top_k=8"],
], ids=lambda a: " ".join(a))
def test_other_odd_settings_are_usage_errors(tmp_path, capsys, argv):
    log = sorted((Path(__file__).parent.parent / "fixtures" / "golden").glob("*.mcap"))[0]
    argv = [str(log) if a == "LOG" else str(tmp_path / "out") if a == "OUT" else a for a in argv]
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    assert "Traceback" not in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
