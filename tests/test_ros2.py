"""The real-robot path: ROS 2 bag import, the agent pass, the live recording API."""

from __future__ import annotations

import itertools
import math
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.errors import InputError
from doraemon_replay.log.doctor import check
from doraemon_replay.log.reader import EpisodeLog
from evaluators.logs import episode_row
from recorders.ros2_import import ImportOptions, import_bag
from tests.conftest import SHARED
from tests.ros2_bags import image_scene, transform, write_image_bag, write_mcap
from tests.ros2_db3 import ACKERMANN_T, ackermann, odometry_scene, tf_scene, write_db3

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
        total = sum(s.moved or 0.0 for s in log.steps())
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
    res = cli("whatif", str(out), "--set", "stuck.window=5")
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
    res = cli("agent-pass", str(log), "--task", "chair", "--vlm", "standin",
              "--out", str(passed))
    assert res.returncode == 0, res.stderr
    assert "cannot caption" in res.stdout
    with EpisodeLog(passed) as out:
        steps = list(out.steps())
        memory = [m.data for m in out.messages(["/doraemon/memory"])]
    assert len(steps) == summary.steps and all(s.stuck is not None for s in steps)
    last = steps[-1].retrieval
    assert any(m["kind"] == "node" for m in memory) and last is not None and last.ranked
    # The robot did not act on the agent's decisions: its steps keep their own (no) action.
    assert all(s.decision is not None and s.action is None and s.chosen is None for s in steps)
    assert main(["view", str(passed), "--save", str(tmp_path / "p.rrd")]) == 0
    res = cli("agent-pass", str(bag), "--out", str(tmp_path / "z.mcap"))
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
        steps = [s.to_json() for s in log.steps()]
        assert all(s["pose_after"] is not None for s in steps)
        assert any(True for _ in log.vlm_records())
    assert episode_row(out)["steps"] == 6


# -- sqlite3 (.db3) bags, written with rosbags' own writer, and what every storage shares --------

def imported(log_path: Path) -> tuple[float, dict, list[dict]]:
    with EpisodeLog(log_path) as log:
        steps = [s.to_json() for s in log.steps()]
        return sum(s["moved"] for s in steps), log.metadata["provenance"], steps


def test_a_bare_humble_db3_with_odometry_imports_and_eval_and_view_accept_it(tmp_path, capsys):
    events, truth = odometry_scene(frame="map")
    db3 = write_db3(tmp_path / "robot", events, humble=True, bare=True)
    assert db3.suffix == ".db3" and not (tmp_path / "robot").exists()  # no metadata.yaml at all
    out = tmp_path / "robot.mcap"
    assert main(["import-ros2", str(db3), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "sqlite3, types of humble" in printed and "map -> base_link" in printed
    total, prov, _ = imported(out)
    assert abs(total - truth["path_length"]) < 1e-6 * truth["path_length"]
    assert prov["frames"] == {"world": "map", "base": "base_link"}
    assert prov["storage"] == "sqlite3" and prov["distro"].startswith("humble")
    assert check(out).status == "healthy"
    assert main(["eval", str(out)]) == 0
    assert episode_row(out)["path_length"] == pytest.approx(truth["path_length"], rel=1e-6)
    assert main(["view", str(out), "--save", str(tmp_path / "robot.rrd")]) == 0
    res = cli("agent-pass", str(out), "--task", "chair", "--out",
              str(tmp_path / "pass.mcap"))
    assert res.returncode == 3 and "needs camera images" in res.stderr  # refused, as for MCAP
    assert not (tmp_path / "pass.mcap").exists()


@pytest.mark.parametrize("base_link", [True, False])
def test_a_tf_only_bag_folder_latches_the_static_transform_for_the_whole_bag(tmp_path, base_link):
    events, truth = tf_scene(base_link=base_link, static_at_s=2.0)
    folder = write_db3(tmp_path / "tf_bag", events)
    assert (folder / "metadata.yaml").exists()
    out = tmp_path / "tf.mcap"
    res = cli("import-ros2", str(folder), "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert f"odom -> {truth['base']}" in res.stdout
    total, prov, steps = imported(out)
    # base_link is 0.3 m ahead of base_footprint: its circle is longer, from the first step on
    assert abs(total - truth["path_length"]) < 1e-6 * truth["path_length"]
    assert prov["frames"] == {"world": "odom", "base": truth["base"]}
    assert prov["distro"] == "jazzy (metadata.yaml)"
    assert prov["topics"]["pose"] == ("/tf,/tf_static (tf)" if base_link else "/tf (tf)")
    assert steps[0]["t_ns"] == 0 and len(steps) == 9


def test_frame_options_name_the_chain(tmp_path):
    events, _ = tf_scene()
    folder = write_db3(tmp_path / "tf_bag", events)
    foot = import_bag(folder, tmp_path / "f.mcap", ImportOptions(base_frame="base_footprint"))
    assert foot.frames == ("odom", "base_footprint")
    assert foot.path_length == pytest.approx(tf_scene(base_link=False)[1]["path_length"], rel=1e-6)
    with pytest.raises(InputError, match="the TF tree has frames base_footprint, base_link, odom"):
        import_bag(folder, tmp_path / "m.mcap", ImportOptions(world_frame="map"))


def test_an_images_db3_bag_imports_like_its_mcap_twin_and_the_agent_pass_runs(tmp_path):
    events, truth = image_scene(seconds=4.0, odometry_topic=False)
    folder = write_db3(tmp_path / "cam", events)
    write_mcap(tmp_path / "cam.mcap", events)
    log = tmp_path / "cam_log.mcap"
    res = cli("import-ros2", str(folder), "--out", str(log), "--on-image")
    assert res.returncode == 0, res.stderr
    twin = import_bag(tmp_path / "cam.mcap", tmp_path / "twin.mcap", ImportOptions(policy="image"))
    total, prov, steps = imported(log)
    _, twin_prov, twin_steps = imported(tmp_path / "twin.mcap")
    assert len(steps) == truth["images"] == twin.steps
    assert abs(total - truth["path_length"]) < 0.01 * truth["path_length"]
    assert [s["pose"] for s in steps] == [s["pose"] for s in twin_steps]  # one code path
    assert [s["camera_pose"] for s in steps] == [s["camera_pose"] for s in twin_steps]
    assert all(s["camera_pose"] is not None for s in steps)
    assert prov["topics"] == twin_prov["topics"] and prov["storage"] == "sqlite3"
    row = episode_row(log)
    assert row["aori_paper"] is not None and 0.0 <= row["aori_paper"] <= 1.0
    assert main(["view", str(log), "--save", str(tmp_path / "cam.rrd")]) == 0
    passed = tmp_path / "pass.mcap"
    res = cli("agent-pass", str(log), "--task", "chair", "--vlm", "standin",
              "--out", str(passed))
    assert res.returncode == 0, res.stderr
    with EpisodeLog(passed) as out:
        assert len([s.to_json() for s in out.steps()]) == len(steps)
    assert main(["view", str(passed), "--save", str(tmp_path / "p.rrd")]) == 0


@pytest.mark.parametrize("humble", [False, True])
def test_custom_types_are_skipped_with_a_count_unless_they_are_the_pose(tmp_path, humble):
    events, truth = odometry_scene()
    events += [("/ackermann_cmd", ACKERMANN_T, t, ackermann(t)) for _, _, t, _ in events[:50]]
    events.sort(key=lambda e: e[2])
    folder = write_db3(tmp_path / "car", events, humble=humble)
    s = import_bag(folder, tmp_path / "car.mcap")
    assert s.skipped["custom_type_messages"] == 50
    assert any("/ackermann_cmd (ackermann_msgs/msg/AckermannDriveStamped) x50" in n
               for n in s.notes)
    assert s.path_length == pytest.approx(truth["path_length"], rel=1e-6)
    with pytest.raises(InputError, match="a custom type"):
        import_bag(folder, tmp_path / "x.mcap", ImportOptions(pose_topic="/ackermann_cmd"))


def test_stamps_of_zero_fall_back_to_log_time_with_a_note(tmp_path):
    events, truth = odometry_scene(zero_stamps=True)
    db3 = write_db3(tmp_path / "zero", events, bare=True)
    s = import_bag(db3, tmp_path / "zero.mcap")
    assert any(n.startswith("stamps of zero on /odom") for n in s.notes)
    total, prov, steps = imported(tmp_path / "zero.mcap")
    assert prov["first_stamp_ns"] == 1_000_000_000  # the log time of the first message
    assert [st["t_ns"] for st in steps[:3]] == [0, 1_000_000_000, 2_000_000_000]
    assert total == pytest.approx(truth["path_length"], rel=1e-6)


def test_a_pose_topic_of_all_zeros_is_not_chosen_over_a_moving_one(tmp_path):
    events, truth = odometry_scene(topic="/odometry/filtered", standing="/odom")
    s = import_bag(write_db3(tmp_path / "two", events, bare=True), tmp_path / "two.mcap")
    assert s.topics["pose"] == "/odometry/filtered (odometry)"
    assert any("/odom has positions all zero" in n for n in s.notes)
    assert s.path_length == pytest.approx(truth["path_length"], rel=1e-6)


def test_split_db3_files_read_in_order_with_and_without_metadata_yaml(tmp_path):
    import yaml

    events, truth = odometry_scene()
    half = len(events) // 2
    first = write_db3(tmp_path / "a", events[:half])
    second = write_db3(tmp_path / "b", events[half:])
    bare = tmp_path / "bare_split"
    bare.mkdir()
    (first / "a.db3").rename(bare / "run_2.db3")
    (second / "b.db3").rename(bare / "run_10.db3")  # after run_2 by number, not by letters
    s = import_bag(bare, tmp_path / "bare.mcap")
    assert s.path_length == pytest.approx(truth["path_length"], rel=1e-6)
    listed = tmp_path / "listed"
    listed.mkdir()
    shutil.copy(bare / "run_2.db3", listed / "z_first.db3")
    shutil.copy(bare / "run_10.db3", listed / "a_second.db3")
    meta = yaml.safe_load((first / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"] = ["z_first.db3", "a_second.db3"]
    info["topics_with_message_count"][0]["message_count"] = len(events)
    info["message_count"] = len(events)
    (listed / "metadata.yaml").write_text(yaml.safe_dump(meta))
    s2 = import_bag(listed, tmp_path / "listed.mcap")
    assert s2.path_length == pytest.approx(truth["path_length"], rel=1e-6)
    with EpisodeLog(tmp_path / "listed.mcap") as log:
        assert log.metadata["provenance"]["bag"] == [str(listed / "z_first.db3"),
                                                    str(listed / "a_second.db3")]


def test_a_file_that_is_neither_storage_says_what_it_is(tmp_path, capsys):
    events, _ = odometry_scene(seconds=2.0)
    ours = tmp_path / "ours.mcap"
    import_bag(write_db3(tmp_path / "b", events, bare=True), ours)
    other = tmp_path / "notes.db3"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE notes (id INTEGER PRIMARY KEY, text TEXT)")
    con.commit()
    con.close()
    foreign = tmp_path / "foreign.mcap"
    with foreign.open("wb") as fh:
        from mcap.writer import Writer

        w = Writer(fh)
        w.start(profile="x-lidar", library="some-tool 1.0")
        w.finish()
    (tmp_path / "ros1.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(64))
    (tmp_path / "empty.db3").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("hello\n")
    cases = {ours: "one of our own logs", other: "a SQLite database that is not a rosbag2 bag",
             foreign: "an MCAP file from another tool (profile 'x-lidar'",
             tmp_path / "ros1.bag": "a ROS 1 bag", tmp_path / "empty.db3": "an empty file",
             tmp_path / "text.mcap": "neither MCAP nor SQLite",
             tmp_path / "nothing_here": "no such bag"}
    for path, what in cases.items():
        assert main(["import-ros2", str(path), "--out", str(tmp_path / "x.mcap")]) == 3
        lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(lines) == 1 and what in lines[0], (path, lines)
        assert "accepted: a rosbag2 .db3 (sqlite3) or .mcap file, or a bag folder" in lines[0]
    assert not (tmp_path / "x.mcap").exists()


def test_a_custom_definition_that_does_not_parse_is_noted_not_fatal(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    events, truth = odometry_scene(seconds=3.0)
    folder = write_db3(tmp_path / "odo", events)
    odd = tmp_path / "odd"
    with Writer(odd, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection("/weird", "weird_msgs/msg/Odd", msgdef="float64[ x\n%%%",
                              rihs01="RIHS01_" + "0" * 64)
        for k in range(3):
            w.write(conn, 1_000_000_000 + k, b"\x00\x01\x00\x00garbage")
    bare = tmp_path / "split"
    bare.mkdir()
    (folder / "odo.db3").rename(bare / "run_0.db3")
    (odd / "odd.db3").rename(bare / "run_1.db3")
    s = import_bag(bare, tmp_path / "odd.mcap")
    assert s.skipped["custom_type_messages"] == 3
    assert any("cannot be parsed: weird_msgs/msg/Odd" in n for n in s.notes)
    assert s.path_length == pytest.approx(truth["path_length"], rel=1e-6)


def test_a_map_frame_that_starts_late_is_used_and_the_note_names_the_fuller_world(tmp_path):
    events, truth = tf_scene(seconds=8.0)
    late = [("/tf", "tf2_msgs/msg/TFMessage", t, {"transforms": [transform(
        t, "map", "odom", 1.0, 0.0, 0.0, {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0})]})
        for topic, _, t, _ in events if topic == "/tf" and t >= 4_000_000_000]
    events = sorted(events + late, key=lambda e: e[2])
    folder = write_db3(tmp_path / "late_map", events)
    s = import_bag(folder, tmp_path / "map.mcap")
    assert s.frames == ("map", "base_link") and s.skipped["pose_without_transform"] > 0
    assert any("--world-frame odom for more of the path" in n for n in s.notes)
    full = import_bag(folder, tmp_path / "odom.mcap", ImportOptions(world_frame="odom"))
    assert full.frames == ("odom", "base_link")
    assert full.path_length == pytest.approx(truth["path_length"], rel=1e-6)


def test_a_bags_compressed_rgb_frames_are_kept_as_they_came(tmp_path):
    """Format 1.3: an import of JPEG (or PNG) RGB frames writes the bag's own bytes in a
    foxglove.CompressedImage, not re-encoded; the reader decodes them with OpenCV."""
    import cv2
    import numpy as np

    from doraemon_replay.log.reader import image_pixels
    from doraemon_replay.log.schema import RGB
    from tests.ros2_bags import DEFINITIONS
    from tests.test_fuzz_ros2 import COMPRESSED, COMPRESSED_T

    events, truth = image_scene(seconds=3.0)
    frames = []
    converted = []
    for topic, ty, t, msg in events:
        if topic == "/camera/color/image_raw":
            rgb = np.frombuffer(msg["data"], np.uint8).reshape(msg["height"], msg["width"], 3)
            jpeg = cv2.imencode(".jpg", rgb[..., ::-1])[1].tobytes()
            frames.append(jpeg)
            converted.append(("/camera/color/image_raw/compressed", COMPRESSED_T, t,
                              {"header": msg["header"], "format": "rgb8; jpeg compressed bgr8",
                               "data": jpeg}))
        else:
            converted.append((topic, ty, t, msg))
    DEFINITIONS.setdefault(COMPRESSED_T, COMPRESSED)
    bag, log = tmp_path / "jpeg.mcap", tmp_path / "log.mcap"
    write_mcap(bag, converted)
    summary = import_bag(bag, log, ImportOptions(policy="image"))
    assert summary.steps == truth["images"]
    with EpisodeLog(log) as lg:
        msgs = list(lg.messages([RGB]))
        assert {m.schema for m in msgs} == {"foxglove.CompressedImage"}
        assert [m.data.format for m in msgs] == ["jpeg"] * len(msgs)
        assert {bytes(m.data.data) for m in msgs} <= set(frames)  # the bag's bytes, as they came
        want = cv2.cvtColor(cv2.imdecode(np.frombuffer(frames[0], np.uint8), cv2.IMREAD_COLOR),
                            cv2.COLOR_BGR2RGB)
        first = next(m for m in msgs if bytes(m.data.data) == frames[0])
        assert np.array_equal(image_pixels(first.data, rgb=True), want)
    assert check(log).status == "healthy"
