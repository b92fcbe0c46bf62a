"""The Ray executor on a real local Ray cluster (127.0.0.1 only): every output byte for byte
the same as the local executor's, a killed worker's episode retried into the identical log,
and vlm.requests_per_minute held across workers."""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from tests.loopback import Reply, ScriptedServer, openai_ok

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--set", "sim.width=160", "--set", "sim.height=90", "--set", "ablation.dorsal_stream=false"]
RECORD = ["record", "--house-seed", "1", "--max-steps", "8", *SMALL]
LOOPBACK = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
KEY = "loopback-key"
# Ray 2.61 turns token authentication on by default: the test's cluster and every client of it
# share one token, handed over in the environment as a user's cluster would (README).
RAY_TOKEN = secrets.token_hex(32)


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
               HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1", OPENAI_API_KEY=KEY, RAY_AUTH_TOKEN=RAY_TOKEN,
               **LOOPBACK)
    env.pop("RAY_ADDRESS", None)
    return env


def cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    res = subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args],
                         capture_output=True, text=True, timeout=300, env=env or _env(), cwd=ROOT)
    return res


def ok(res: subprocess.CompletedProcess[str]) -> subprocess.CompletedProcess[str]:
    assert res.returncode == 0, res.stderr[-3000:]
    return res


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """``ray start --head`` on 127.0.0.1 with 2 CPUs, no dashboard, no usage statistics, a
    short temp dir (Unix socket paths are limited to 107 characters); stopped afterwards by
    ending its own process group (``ray stop`` would end every Ray on the machine)."""
    pytest.importorskip("ray")
    ray_cli = Path(sys.executable).parent / "ray"
    temp = tempfile.mkdtemp(prefix="dr", dir="/tmp")
    port = _free_port()
    head = subprocess.Popen(
        [str(ray_cli), "start", "--head", "--block", "--num-cpus", "2",
         "--node-ip-address", "127.0.0.1", "--port", str(port), "--temp-dir", temp,
         "--include-dashboard=false", "--disable-usage-stats"],
        env=_env(), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        start_new_session=True)
    address = f"127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if head.poll() is not None:
                pytest.fail(f"ray start failed: {head.stderr.read().decode()[-2000:]}")  # type: ignore[union-attr]
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.5)
        else:
            pytest.fail("ray start did not open its port in 120 s")
        yield address
    finally:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(head.pid, sig)
            except ProcessLookupError:
                break
            try:
                head.wait(timeout=5)
            except subprocess.TimeoutExpired:
                continue
            time.sleep(1.0)  # the group's other members end after the head process
        shutil.rmtree(temp, ignore_errors=True)


def ray_flags(address: str) -> list[str]:
    return ["--executor", "ray", "--ray-address", address]


def files_of(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def local_logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("local") / "logs"
    ok(cli(*RECORD, "--episodes", "2", "--out", str(out)))
    assert len(list(out.glob("*.mcap"))) == 2
    return out


def test_ray_without_the_extra_is_a_usage_error_with_the_install_line(tmp_path, monkeypatch,
                                                                       capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    code = main(["eval", str(tmp_path / "a.mcap"), "--executor", "ray"])
    err = capsys.readouterr().err
    assert code == 2
    assert "pip install 'doraemon-replay[ray]'" in err and len(err.strip().splitlines()) == 1


def test_ray_address_without_ray_executor_is_a_usage_error(tmp_path, capsys):
    assert main(["eval", str(tmp_path / "a.mcap"), "--ray-address", "127.0.0.1:1"]) == 2
    assert "--executor ray" in capsys.readouterr().err


def test_an_unreachable_cluster_is_one_line_and_exit_4(tmp_path, capsys):
    pytest.importorskip("ray")
    code = main(["eval", str(tmp_path / "a.mcap"), "--executor", "ray", "--ray-address",
                 f"127.0.0.1:{_free_port()}"])
    err = capsys.readouterr().err
    assert code == 4 and "cannot reach the Ray cluster" in err and "--ray-address" in err


def test_record_on_ray_matches_local_byte_for_byte(cluster, local_logs, tmp_path):
    shared = tmp_path / "shared"
    res = ok(cli(*RECORD, "--episodes", "2", "--out", str(shared), *ray_flags(cluster)))
    assert files_of(shared) == files_of(local_logs)  # nothing else: no probe, claim or partial
    assert res.stdout.count("episode ") == 2
    driver = tmp_path / "driver"
    ok(cli(*RECORD, "--episodes", "2", "--out", str(driver), *ray_flags(cluster),
           "--ray-files", "driver"))
    assert files_of(driver) == files_of(local_logs)


def test_replay_sweep_and_eval_on_ray_match_local(cluster, local_logs, tmp_path):
    logs = [str(p) for p in sorted(local_logs.glob("*.mcap"))]
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    outputs: dict[str, dict[str, object]] = {}
    for name, flags in (("local", ["--workers", "2"]), ("ray", ray_flags(cluster))):
        d = tmp_path / name
        d.mkdir()
        replay = ok(cli("replay", *logs, "--report", str(d / "replay.json"), *flags))
        # A log that fails for a reason of its own is reported (exit 3); the others finish.
        with_bad = cli("replay", logs[0], str(bad), logs[1], *flags)
        assert with_bad.returncode == 3 and "bad.mcap: unreadable" in with_bad.stdout + with_bad.stderr
        assert with_bad.stdout.count("steps match") == 2
        sweep = ok(cli("sweep", *logs, "--grid", "retrieval.top_k=4,8", "--out",
                       str(d / "sweep.parquet"), *flags))
        ev = ok(cli("eval", *logs, "--out", str(d / "rows.parquet"), "--csv", str(d / "rows.csv"),
                    *flags))
        outputs[name] = {"files": files_of(d), "replay": replay.stdout, "bad": with_bad.stdout,
                         "sweep": sweep.stdout.replace(str(d), "OUT"),
                         "eval": ev.stdout.replace(str(d), "OUT")}
    assert "2 matched, 0 diverged" in str(outputs["local"]["replay"])
    assert json.loads(outputs["local"]["files"]["replay.json"])[0]["ok"]  # type: ignore[index]
    assert outputs["ray"] == outputs["local"]
    # The log bytes travel through the driver: the same table.
    d = tmp_path / "ray-driver"
    d.mkdir()
    ev = ok(cli("eval", *logs, "--out", str(d / "rows.parquet"), "--csv", str(d / "rows.csv"),
                *ray_flags(cluster), "--ray-files", "driver"))
    assert ev.stdout.replace(str(d), "OUT") == outputs["local"]["eval"]
    assert files_of(d)["rows.parquet"] == outputs["local"]["files"]["rows.parquet"]  # type: ignore[index]


def test_killed_worker_is_retried_into_the_identical_log(cluster, tmp_path):
    """SIGKILL the Ray worker recording an episode (its pid is in the episode's claim file):
    Ray retries the task, the retry takes over the dead claim, and the folder ends up with
    exactly the log the local executor writes."""
    args = [*RECORD[:-len(SMALL)], "--first-episode", "2", "--episodes", "1", "--max-steps", "30",
            *SMALL]
    shared = tmp_path / "shared"
    cmd = [sys.executable, "-m", "doraemon_replay.cli.main", *args, "--out", str(shared),
           *ray_flags(cluster)]
    run = subprocess.Popen(cmd, env=_env(), cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    killed = None
    try:
        deadline = time.monotonic() + 240
        while killed is None and run.poll() is None and time.monotonic() < deadline:
            partials = list(shared.glob("*.mcap.partial")) if shared.is_dir() else []
            claims = list(shared.glob("*.mcap.claim")) if shared.is_dir() else []
            if partials and claims:
                try:
                    killed = int(json.loads(claims[0].read_text())["pid"])
                except (OSError, ValueError, KeyError):
                    continue  # the claim is being written
                assert killed != run.pid  # a Ray worker, not the driver
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.02)
        out, err = run.communicate(timeout=240)
    finally:
        if run.poll() is None:
            run.kill()
    assert killed is not None, "the episode finished before a worker could be killed"
    assert run.returncode == 0, err[-3000:]
    assert "episode   2" in out
    local = tmp_path / "local"
    ok(cli(*args, "--out", str(local)))
    assert files_of(shared) == files_of(local)
    assert len(files_of(shared)) == 1


def _sigint_default() -> None:
    """The child takes Ctrl-C as a terminal's job does: a shell that starts the suite in the
    background leaves SIGINT ignored, and an ignored signal stays ignored across exec."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_cancels_the_tasks_and_finishes_running_episodes_as_interrupted(cluster, tmp_path):
    shared = tmp_path / "shared"
    # A slow live VLM that never stops the agent: the episode is surely running at Ctrl-C.
    reply = Reply(200, openai_ok('Going on.\n{"done": 0, "action": 1}'), delay_s=0.2)
    with ScriptedServer([reply]) as srv:
        cmd = [sys.executable, "-m", "doraemon_replay.cli.main", *RECORD[:-len(SMALL)],
               "--episodes", "3", "--max-steps", "500", *SMALL, "--vlm", "openai",
               "--vlm-base-url", srv.url + "/v1", "--vlm-model", "m", "--out", str(shared),
               *ray_flags(cluster), "--workers", "1"]
        run = subprocess.Popen(cmd, env=_env(), cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
        try:
            deadline = time.monotonic() + 240
            while run.poll() is None and time.monotonic() < deadline:
                if len(srv.seen) >= 3:  # decomposed and stepping
                    run.send_signal(signal.SIGINT)
                    break
                time.sleep(0.05)
            _, err = run.communicate(timeout=120)
        finally:
            if run.poll() is None:
                run.kill()
    assert run.returncode == 130, err[-3000:]
    assert "interrupted" in err
    from doraemon_replay.log.reader import EpisodeLog

    logs = sorted(shared.iterdir())
    assert len(logs) == 1 and logs[0].suffix == ".mcap"  # no partial, claim or probe left
    with EpisodeLog(logs[0]) as log:
        assert log.episode().stop_reason == "interrupted"


def _timed(srv: ScriptedServer) -> list[float]:
    """Arrival times of the server's requests (appended as each one is seen)."""
    times: list[float] = []

    class Seen(list):  # type: ignore[type-arg]
        def append(self, item: object) -> None:
            times.append(time.monotonic())
            super().append(item)

    srv.seen = Seen()
    return times


def _most_in_a_window(times: list[float], window: float) -> int:
    return max(sum(1 for u in times if t <= u < t + window) for t in times)


@pytest.mark.parametrize("executor", ["local", "ray"])
def test_requests_per_minute_caps_live_requests_across_workers(cluster, tmp_path, executor):
    rpm = 120  # one request every 0.5 s, whatever the number of workers
    reply = Reply(200, openai_ok('Going on.\n{"done": 0, "action": 1}'))
    with ScriptedServer([reply]) as srv:
        times = _timed(srv)
        flags = ["--workers", "2"] if executor == "local" else ray_flags(cluster)
        ok(cli("record", "--house-seed", "1", "--episodes", "2", "--max-steps", "4", *SMALL,
               "--vlm", "openai", "--vlm-base-url", srv.url + "/v1", "--vlm-model", "m",
               "--set", f"vlm.requests_per_minute={rpm}", "--out", str(tmp_path / "logs"),
               *flags))
    assert len(times) >= 10  # both episodes asked, so the cap had work to do
    # 4 in any 2 s, plus one: a request leaves up to a scheduling delay after its turn.
    assert _most_in_a_window(times, 2.0) <= 5
    assert times[-1] - times[0] >= 0.9 * (len(times) - 1) * 60 / rpm
