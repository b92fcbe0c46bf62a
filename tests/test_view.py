"""`doraemon view` writes .rrd files headless; the rerun CLI reads them back."""

from __future__ import annotations

import math
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.records import PoseRecord, StepRecord
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.types import Pose
from doraemon_replay.viz.blueprint import entities as blueprint_entities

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
            "/world/camera", "/world/house/walls", "/world/house/objects", "/world/robot",
            "/world/trajectory/0000",
            "/map/house/walls", "/map/house/objects", "/map/house/targets",
            "/map/trajectory/0000", "/map/robot", "/map/robot/heading", "/map/memory/nodes/000",
            "/map/memory/edges/000", "/map/memory/areas", "/map/memory/rooms", "/map/retrieval",
            "/metrics/aori/paper", "/metrics/aori/position", "/metrics/stuck/score",
            "/metrics/stuck/threshold", "/metrics/motion/eta",
            "/metrics/motion/rho", "/metrics/retrieval/top_score",
            "/metrics/retrieval/failure_threshold", "/metrics/decision/stop_vote",
            "/metrics/decision/precision_mode", "/vlm/exec", "/vlm/stop", "/vlm/caption",
            "/vlm/decompose", "/vlm/exchange", "/agent/knowledge_graph", "/agent/source"]


def test_view_saves_an_rrd_with_every_entity(tmp_path):
    rrd = tmp_path / "v.rrd"
    assert main(["view", str(GOLDEN[0]), "--save", str(rrd)]) == 0
    text = stats(rrd)
    for entity in EXPECTED:
        assert f"{entity}:" in text, entity
    assert "/map/aori_grid/" in text
    logged = [line.strip().split(":")[0] for line in text.splitlines()
              if line.strip().startswith("/")]
    for root in blueprint_entities([""]):  # every entity the blueprint's views name has data
        assert any(e == root or e.startswith(root + "/") for e in logged), root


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
            w.record(i * 10**9, StepRecord(step=i, t_ns=i * 10**9, pose=PoseRecord.of(pose),
                                           moved=0.5))
            w.end_step()
    rrd = tmp_path / "robot.rrd"
    assert main(["view", str(robot), "--save", str(rrd)]) == 0
    text = stats(rrd)
    assert "/map/trajectory/0000:" in text and "/metrics/stuck/score:" in text
    assert "/camera/rgb:" not in text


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


def _series(rrd: Path, entity: str) -> dict[int, float]:
    """The scalar per step of one series entity of an .rrd (NaN where the view logged none)."""
    from rerun.chunk import RrdReader

    out: dict[int, float] = {}
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path != entity:
            continue
        data = chunk.to_record_batch().to_pydict()
        if "step" not in data:
            continue  # the static series style
        for k, v in zip(data["step"], data["Scalars:scalars"], strict=True):
            out[int(k)] = float(v[0])
    return out


def _same(view: dict[int, float], eval_series: list[float | None]) -> None:
    assert sorted(view) == list(range(len(eval_series)))
    for k, e in enumerate(eval_series):
        v = view[k]
        assert (math.isnan(v) and e is None) or v == e, (k, v, e)


def test_view_and_eval_agree_under_the_authors_code_preset(tmp_path):
    from evaluators.logs import evaluate_log

    out = tmp_path / "logs"
    assert main(["record", "--house-seed", "3", "--episodes", "1", "--preset", "authors_code",
                 "--set", "sim.width=160", "--set", "sim.height=90", "--max-steps", "14",
                 "--out", str(out)]) == 0
    log = next(out.glob("*.mcap"))
    rrd = tmp_path / "a.rrd"
    assert main(["view", str(log), "--save", str(rrd)]) == 0
    res = evaluate_log(log)
    assert res["aori_paper_series"] and res["stuck"]["scores"]
    _same(_series(rrd, "/metrics/aori/paper"), res["aori_paper_series"])
    _same(_series(rrd, "/metrics/aori/position"), res["aori_position_series"])
    _same(_series(rrd, "/metrics/stuck/score"), res["stuck"]["scores"])
    _same(_series(rrd, "/metrics/motion/eta"), res["stuck"]["eta"])
    _same(_series(rrd, "/metrics/motion/rho"), res["stuck"]["rho"])
    threshold = set(_series(rrd, "/metrics/stuck/threshold").values())
    from doraemon_replay.config import preset

    assert threshold == {preset("authors_code").stuck.score_threshold}


def test_the_recording_grows_by_the_same_bytes_per_step_however_long_the_log(tmp_path):
    from rerun.chunk import RrdReader

    from bench.view_bench import synthetic_log

    sizes = {}
    for n in (64, 256, 448):  # windows of 192 steps: a whole number of every piece's period
        log = synthetic_log(tmp_path / f"w{n}.mcap", n)
        rrd = tmp_path / f"w{n}.rrd"
        assert main(["view", str(log), "--save", str(rrd)]) == 0
        # the data itself: the file's compression depends on how the SDK batched the rows
        sizes[n] = sum(c.to_record_batch().nbytes for c in RrdReader(rrd).stream())
    early = (sizes[256] - sizes[64]) / 192
    late = (sizes[448] - sizes[256]) / 192
    assert late <= 1.05 * early, (early, late, sizes)


def _free_pair() -> int:
    import socket

    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        try:
            with socket.socket() as a, socket.socket() as b:
                a.bind(("127.0.0.1", port))
                b.bind(("127.0.0.1", port + 1))
            return port
        except OSError:
            continue
    pytest.skip("no two consecutive free ports on 127.0.0.1")


def _sigint_default() -> None:
    """The child takes Ctrl-C as a terminal's job does: a shell that starts the suite in the
    background leaves SIGINT ignored, and an ignored signal stays ignored across exec."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_view_web_serves_prints_the_url_and_stops_on_sigint(tmp_path):
    import urllib.request

    port = _free_pair()
    env = {k: v for k, v in __import__("os").environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.Popen([sys.executable, "-m", "doraemon_replay.cli.main", "view",
                             str(GOLDEN[0]), "--web", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_sigint_default)
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("Ctrl-C"):
                break
        text = "".join(lines)
        url = f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{port + 1}%2Fproxy"
        assert url in text, text
        assert f"-L {port}:127.0.0.1:{port} -L {port + 1}:127.0.0.1:{port + 1}" in text
        with urllib.request.urlopen(url, timeout=10) as page:
            assert page.status == 200 and b"the_canvas_id" in page.read()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    assert "Traceback" not in err and err.strip() == "doraemon view: interrupted"
    import socket

    for p in (port, port + 1):  # both ports closed again
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", p)) != 0


def test_view_web_refuses_a_busy_port(tmp_path):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        res = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", "view",
                              str(GOLDEN[0]), "--web", "--port", str(port)],
                             capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "in use" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
