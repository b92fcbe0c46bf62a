"""The CLI: one clear line per error and the documented exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mujoco
import pytest

from doraemon_replay.cli.main import main


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args],
                          capture_output=True, text=True, timeout=300)


def _one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


def test_sim_writes_the_same_image_bytes_twice(tmp_path, capsys):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    assert main(["sim", "--house-seed", "3", "--out", str(a), "--set", "sim.width=160"]) == 0
    assert main(["sim", "--house-seed", "3", "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes() and a.stat().st_size > 1000
    out = capsys.readouterr().out
    assert "house seed 3" in out and "living_room" in out


def test_sim_json_and_spec_out(tmp_path, capsys):
    spec = tmp_path / "h.json"
    assert main(["sim", "--house-seed", "2", "--out", str(tmp_path / "h.png"), "--json",
                 "--spec-out", str(spec), "--episodes", "2"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["seed"] == 2 and len(info["episodes"]) == 2
    assert json.loads(spec.read_text())["seed"] == 2


def test_existing_output_is_not_overwritten(tmp_path):
    out = tmp_path / "h.png"
    out.write_bytes(b"mine")
    res = run_cli("sim", "--house-seed", "1", "--out", str(out))
    assert res.returncode == 3 and "--force" in _one_line(res.stderr)
    assert out.read_bytes() == b"mine"


@pytest.mark.parametrize("args,code,needle", [
    (["sim", "--house-seed", "abc", "--out", "x.png"], 2, "non-negative integer"),
    (["sim", "--house-seed", "-4", "--out", "x.png"], 2, "non-negative integer"),
    (["sim", "--house-seed", "1", "--out", "x.png", "--set", "retrieval.topk=3"], 2,
     "retrieval.top_k"),
    (["sim", "--house-seed", "1", "--out", "x.png", "--set", "sim.width=wide"], 2, "sim.width"),
    (["sim", "--house-seed", "1", "--out", "x.png", "--episodes", "1", "--target", "unicorn"],
     3, "unicorn"),
    (["sim", "--out", "x.png", "--nonsense"], 2, "unrecognized"),
    (["frobnicate"], 2, "invalid choice"),
])
def test_errors_are_one_line_with_the_tables_code(tmp_path, args, code, needle):
    args = [str(tmp_path / a) if a.endswith(".png") else a for a in args]
    res = run_cli(*args)
    assert res.returncode == code, res.stderr
    assert needle in _one_line(res.stderr)


def _user_scene(tmp_path: Path) -> tuple[Path, Path]:
    spec = mujoco.MjSpec()
    for name, pos, size in (("w_s", (2, -0.05, 1), (2.1, 0.05, 1)), ("w_n", (2, 4.05, 1), (2.1, 0.05, 1)),
                            ("w_w", (-0.05, 2, 1), (0.05, 2.1, 1)), ("w_e", (4.05, 2, 1), (0.05, 2.1, 1))):
        spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos)
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1])
    chair = spec.worldbody.add_body(name="my_chair", pos=[3.0, 3.0, 0.0])
    chair.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.25, 0.25, 0.45], pos=[0, 0, 0.45],
                   rgba=[0.8, 0.2, 0.2, 1])
    xml = tmp_path / "flat.xml"
    xml.write_text(spec.to_xml())
    targets = tmp_path / "targets.json"
    targets.write_text(json.dumps({"objects": [{"id": 1, "category": "chair", "body": "my_chair"}],
                                   "bounds": [-0.2, -0.2, 4.2, 4.2]}))
    return xml, targets


def test_user_mjcf_scene_loads_and_runs_an_episode(tmp_path, small_config):
    from doraemon_replay.sim.env import NavEnv
    from doraemon_replay.sim.follower import ShortestPathFollower
    from doraemon_replay.sim.houses import open_house

    xml, targets = _user_scene(tmp_path)
    assert main(["sim", "--mjcf", str(xml), "--targets", str(targets), "--out",
                 str(tmp_path / "flat.png"), "--episodes", "1"]) == 0
    house = open_house(small_config, mjcf=str(xml), targets=str(targets))
    assert house.spec.source == "mjcf" and house.spec.objects[0].category == "chair"
    env = NavEnv(house, small_config)
    _, info = env.reset(seed=0)
    follower = ShortestPathFollower(env.world, "chair")
    for _ in range(20):
        obs, _, term, trunc, info = env.step(follower.act(env.pose))
        if term or trunc:
            break
    assert term and info["success"]
    assert 1 in set(obs.segmentation.ravel().tolist())
    env.close()


def test_bad_mjcf_and_bad_targets_exit_3(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><geom type='box'/></worldbody>")
    res = run_cli("sim", "--mjcf", str(bad), "--targets", str(bad), "--out", str(tmp_path / "x.png"))
    assert res.returncode == 3 and "MJCF" in _one_line(res.stderr)
    xml, _ = _user_scene(tmp_path)
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"objects": [{"id": 1, "category": "chair", "body": "nope"}]}))
    res = run_cli("sim", "--mjcf", str(xml), "--targets", str(wrong), "--out", str(tmp_path / "y.png"))
    assert res.returncode == 3 and "nope" in _one_line(res.stderr)
    res = run_cli("sim", "--mjcf", str(tmp_path / "missing.xml"), "--out", str(tmp_path / "z.png"))
    assert res.returncode == 3 and "no such" in _one_line(res.stderr)


def test_demo_replaces_only_its_own_output(tmp_path, capsys):
    out = tmp_path / "demo"
    small = ["--set", "sim.width=160", "--set", "sim.height=90", "--set", "sim.max_steps=8",
             "--set", "goat.max_steps_per_subgoal=4"]
    assert main(["demo", "--out", str(out), "--episodes", "2", *small]) == 0
    text = capsys.readouterr().out
    logs = sorted((out / "logs").glob("*.mcap"))
    assert len(logs) == 2 and (out / "house.png").exists()
    # 2 ObjectNav logs and the GOAT episode (3 subgoals: one of each kind) replay exactly
    assert text.count("steps match") == 3 and "not a VLM" in text and "next:" in text
    assert len(list((out / "goat").glob("house3_goat000_*.mcap"))) == 1
    assert "doctor: healthy" in text and (out / "goat.rrd").exists()
    subgoals = __import__("pandas").read_parquet(out / "subgoals.parquet")
    assert sorted(subgoals["kind"]) == ["category", "image", "language"]
    assert "retrieval_followed_rate" in text and "per goal kind" in text
    assert (out / "results.parquet").exists() and (out / "plots" / "groups.png").exists()
    assert len(list(out.glob("demo_*.rrd"))) == 2
    assert main(["demo", "--out", str(out), "--episodes", "1", *small]) == 0
    assert len(list((out / "logs").glob("*.mcap"))) == 1  # its own previous output replaced
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "precious.txt").write_text("keep")
    res = run_cli("demo", "--out", str(mine), "--episodes", "1")
    assert res.returncode == 3 and (mine / "precious.txt").read_text() == "keep"
