"""`doraemon view` writes .rrd files headless; the rerun CLI reads them back."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.types import Pose

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


def rerun_cli() -> str:
    exe = shutil.which("rerun", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.fail("the rerun CLI (rerun-sdk, the viz extra) is not installed")
    return exe


def stats(rrd: Path) -> str:
    subprocess.run([rerun_cli(), "rrd", "verify", str(rrd)], check=True, capture_output=True,
                   timeout=120)
    return subprocess.run([rerun_cli(), "rrd", "stats", str(rrd)], check=True,
                          capture_output=True, text=True, timeout=120).stdout


EXPECTED = ["/camera/rgb", "/camera/rgb/arrows", "/camera/depth", "/camera/segmentation",
            "/world/camera", "/world/house/walls", "/world/house/objects", "/world/trajectory",
            "/world/aori_grid", "/world/memory/nodes", "/world/memory/areas",
            "/world/memory/rooms", "/world/retrieval", "/metrics/aori_paper",
            "/metrics/aori_position", "/metrics/stuck_score", "/metrics/stuck_threshold",
            "/metrics/eta", "/metrics/rho", "/metrics/retrieval_top", "/metrics/stop_vote",
            "/vlm/exec", "/vlm/stop", "/vlm/caption", "/vlm/decompose", "/agent/knowledge_graph"]


def test_view_saves_an_rrd_with_every_entity(tmp_path):
    rrd = tmp_path / "v.rrd"
    assert main(["view", str(GOLDEN[0]), "--save", str(rrd)]) == 0
    text = stats(rrd)
    for entity in EXPECTED:
        assert f"{entity}:" in text, entity


def test_view_replay_whatif_and_compare(tmp_path, monkeypatch):
    rrd = tmp_path / "r.rrd"
    assert main(["view", str(GOLDEN[0]), "--replay", "--set", "stuck.window=5",
                 "--save", str(rrd)]) == 0
    text = stats(rrd)
    assert "/whatif/stuck_score:" in text
    ab = tmp_path / "ab.rrd"
    assert main(["view", "--compare", str(GOLDEN[0]), str(GOLDEN[1]), "--save", str(ab)]) == 0
    text = stats(ab)
    assert "/A/camera/rgb:" in text and "/B/camera/rgb:" in text
    assert "/replay/divergence:" in text  # the two logs differ from step 0 on
    assert "/replay/diverged:" in text


def test_a_robot_log_without_house_or_images_still_opens(tmp_path):
    robot = tmp_path / "robot.mcap"
    with LogWriter(robot, {"schema_version": "1.0", "source": "robot", "toolkit_version": "x"}) as w:
        for i in range(5):
            pose = Pose(0.5 * i, 0.1 * i, 0.0, 0.1 * i)
            w.json("/doraemon/step", i * 10**9, {"step": i, "t_ns": i * 10**9,
                                                 "pose": pose.to_dict(), "pose_after": None,
                                                 "moved": 0.5, "action": None,
                                                 "candidates": None, "chosen": None})
            w.end_step()
    rrd = tmp_path / "robot.rrd"
    assert main(["view", str(robot), "--save", str(rrd)]) == 0
    text = stats(rrd)
    assert "/world/trajectory:" in text and "/metrics/stuck_score:" in text


def test_bad_input_and_no_display(tmp_path, monkeypatch):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a log")
    res = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", "view", str(junk),
                          "--save", str(tmp_path / "x.rrd")], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 3 and len(res.stderr.strip().splitlines()) == 1
    env = {k: v for k, v in __import__("os").environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    res = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", "view",
                          str(GOLDEN[0])], capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 2 and "--save" in res.stderr
    import doraemon_replay.viz.rerun_view as view

    def missing(*_a, **_k):
        raise ImportError("no rerun")

    monkeypatch.setattr("builtins.__import__", _blocking_import(missing))
    with pytest.raises(Exception, match=r"pip install 'doraemon-replay\[viz\]'"):
        view.rerun()


def _blocking_import(fail):
    import builtins

    real = builtins.__import__

    def imp(name, *args, **kwargs):
        if name == "rerun" or name.startswith("rerun."):
            fail()
        return real(name, *args, **kwargs)

    return imp
