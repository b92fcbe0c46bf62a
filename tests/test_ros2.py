"""The real-robot path: ROS 2 bag import, the agent pass, the live recording API."""

from __future__ import annotations

import itertools
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.doctor import check
from doraemon_replay.log.reader import EpisodeLog
from evaluators.logs import episode_row
from recorders.ros2_import import ImportOptions, import_bag
from tests.conftest import SHARED
from tests.ros2_bags import write_image_bag

ROOT = Path(__file__).resolve().parents[1]
BAGS = SHARED / "data" / "ros2"
needs_shared = pytest.mark.skipif(not BAGS.is_dir(), reason="../shared/data/ros2 is absent")


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args],
                          capture_output=True, text=True, timeout=300)


def odom_path_length(bag: Path) -> float:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with bag.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        pts = [(m.pose.pose.position.x, m.pose.pose.position.y)
               for _, _, _, m in reader.iter_decoded_messages(topics=["/odom"])]
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(pts))


@needs_shared
@pytest.mark.parametrize("policy", [["--every-seconds", "1.0"], ["--every-meters", "1.0"],
                                    ["--every-seconds", "5"]])
def test_nav2_bag_imports_with_the_odometry_path_length(tmp_path, policy):
    bag = BAGS / "nav2_turtlebot.mcap"
    out = tmp_path / "nav2.mcap"
    assert main(["import-ros2", str(bag), "--out", str(out), *policy]) == 0
    truth = odom_path_length(bag)
    with EpisodeLog(out) as log:
        assert log.source == "ros2"
        total = sum(s["moved"] for s in log.steps())
        assert log.metadata["provenance"]["topics"]["pose"].startswith("/odom")
    assert abs(total - truth) <= 0.01 * truth  # independent of the resampling policy
    assert check(out).status == "healthy"


@needs_shared
def test_nav2_log_works_with_eval_view_and_whatif(tmp_path):
    out = tmp_path / "nav2.mcap"
    assert main(["import-ros2", str(BAGS / "nav2_turtlebot.mcap"), "--out", str(out)]) == 0
    row = episode_row(out)
    assert row["spl"] is None and row["success"] is None and row["aori_position"] is not None
    assert row["aori_paper"] is None  # no depth, no intrinsics
    assert main(["view", str(out), "--save", str(tmp_path / "n.rrd")]) == 0
    res = cli("replay", str(out), "--set", "stuck.window=5")
    assert res.returncode == 0 and "stuck flagged" in res.stdout
    res = cli("resim", str(out), "--out", str(tmp_path / "r"))
    assert res.returncode == 3 and "no house" in res.stderr
    goal = cli("import-ros2", str(BAGS / "nav2_turtlebot.mcap"), "--out", str(tmp_path / "g.mcap"),
               "--goal", "0,0")
    assert goal.returncode == 0
    assert episode_row(tmp_path / "g.mcap")["success"] is not None


@needs_shared
@pytest.mark.parametrize("bag,needle", [("talker.mcap", "none of the needed topics"),
                                        ("wrong_rmw_test_0.mcap", "wrong_format")])
def test_foreign_bags_are_refused_with_one_line(tmp_path, bag, needle):
    res = cli("import-ros2", str(BAGS / bag), "--out", str(tmp_path / "x.mcap"))
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 3 and len(lines) == 1 and needle in lines[0]
    if bag == "talker.mcap":
        assert "/topic (std_msgs/msg/String)" in lines[0]
    assert not (tmp_path / "x.mcap").exists()


def test_corrupt_and_missing_bags(tmp_path):
    bag = tmp_path / "img.mcap"
    write_image_bag(bag, seconds=2.0)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    for path in (cut, tmp_path / "missing.mcap"):
        res = cli("import-ros2", str(path), "--out", str(tmp_path / "y.mcap"))
        assert res.returncode == 3 and len(res.stderr.strip().splitlines()) == 1


def test_image_bag_gives_the_paper_aori_and_the_agent_pass_runs(tmp_path):
    bag = tmp_path / "img.mcap"
    truth = write_image_bag(bag, seconds=4.0)
    log = tmp_path / "img_log.mcap"
    summary = import_bag(bag, log, ImportOptions(policy="image"))
    assert summary.steps == truth["images"]
    assert abs(summary.path_length - truth["path_length"]) < 0.01 * truth["path_length"]
    row = episode_row(log)
    assert row["aori_paper"] is not None and 0.0 <= row["aori_paper"] <= 1.0
    passed = tmp_path / "pass.mcap"
    res = cli("replay", str(log), "--agent-pass", "--task", "chair", "--vlm", "standin",
              "--out", str(passed))
    assert res.returncode == 0, res.stderr
    assert "cannot caption" in res.stdout
    with EpisodeLog(passed) as out:
        steps = list(out.steps())
        memory = [m.data for m in out.messages(["/doraemon/memory"])]
    assert len(steps) == summary.steps and all(s["stuck"] is not None for s in steps)
    assert any(m["kind"] == "node" for m in memory) and steps[-1]["retrieval"]["ranked"]
    assert main(["view", str(passed), "--save", str(tmp_path / "p.rrd")]) == 0
    res = cli("replay", str(bag), "--agent-pass", "--out", str(tmp_path / "z.mcap"))
    assert res.returncode == 3  # a bag, not one of our logs: import it first


def test_a_transform_missing_at_some_times_skips_and_counts_those_steps(tmp_path):
    bag = tmp_path / "gap.mcap"
    truth = write_image_bag(bag, seconds=4.0, odometry=False, tf_gap=(1.5, 2.5))
    summary = import_bag(bag, tmp_path / "gap_log.mcap", ImportOptions(policy="image"))
    assert summary.topics["pose"].endswith("(tf)")
    assert summary.skipped["steps_without_pose"] >= 2
    assert summary.steps + summary.skipped["steps_without_pose"] == truth["images"]


def test_live_recording_api_example_runs(tmp_path):
    out = tmp_path / "live.mcap"
    res = subprocess.run([sys.executable, str(ROOT / "examples" / "ros2_like_loop.py"), "--out",
                          str(out), "--steps", "6", "--set", "sim.width=160", "--set",
                          "sim.height=90"], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "MUJOCO_GL": "egl"})
    assert res.returncode == 0, res.stderr
    v = check(out)
    assert v.status == "healthy" and v.steps == 6
    with EpisodeLog(out) as log:
        assert log.source == "robot"
        steps = list(log.steps())
        assert all(s["pose_after"] is not None for s in steps)
        assert any(True for _ in log.vlm_records())
    assert episode_row(out)["steps"] == 6
