"""Ray executor figures: record and eval throughput under ``--executor ray`` against the local
process pool, on the same work, as the CLI runs them.

A Ray head is started once on 127.0.0.1 (2 CPUs, no dashboard, no usage
statistics) and each timed run connects to it with ``--ray-address``, as on a
lab's cluster; the local runs use ``--workers 2``. On a 2-core machine the
ratio is the Ray executor's overhead (task scheduling, a worker per job that
imports the toolkit, the object store), not a speed-up: Ray pays off when the
cluster has more cores than one machine.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EPISODES = 4
STEPS = 10
EVAL_LOGS = 24
RECORD = ["record", "--house-seed", "1", "--episodes", str(EPISODES), "--max-steps", str(STEPS),
          "--set", "sim.width=320", "--set", "sim.height=180"]


# Ray 2.61 turns token authentication on: the bench's cluster and its clients share one token.
_TOKEN = secrets.token_hex(32)


def _env() -> dict[str, str]:
    env = dict(os.environ, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0", RAY_USAGE_STATS_ENABLED="0",
               RAY_AUTH_TOKEN=os.environ.get("RAY_AUTH_TOKEN") or _TOKEN,
               PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH"))
                                          if p),
               MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), HF_HUB_OFFLINE="1",
               TRANSFORMERS_OFFLINE="1")
    env.pop("RAY_ADDRESS", None)
    return env


def _timed(*args: str) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args], check=True,
                   capture_output=True, env=_env(), cwd=ROOT)
    return time.perf_counter() - start


def _head(temp: str) -> tuple[subprocess.Popen[bytes], str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    head = subprocess.Popen(
        [str(Path(sys.executable).parent / "ray"), "start", "--head", "--block", "--num-cpus", "2",
         "--node-ip-address", "127.0.0.1", "--port", str(port), "--temp-dir", temp,
         "--include-dashboard=false", "--disable-usage-stats"],
        env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return head, f"127.0.0.1:{port}"
        time.sleep(0.5)
    raise RuntimeError("ray start did not open its port in 120 s")


def _stop(head: subprocess.Popen[bytes]) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(head.pid, sig)
            head.wait(timeout=5)
            return
        except ProcessLookupError:
            return
        except subprocess.TimeoutExpired:
            continue


def run() -> dict[str, tuple[float, str]]:
    try:
        import ray  # noqa: F401
    except ImportError:
        print("  skipped: the [ray] extra is not installed")
        return {}
    work = Path(tempfile.mkdtemp(prefix="drb", dir="/tmp"))
    head, address = _head(str(work / "r"))
    ray_flags = ["--executor", "ray", "--ray-address", address]
    try:
        t_local = _timed(*RECORD, "--out", str(work / "local"), "--workers", "2")
        t_ray = _timed(*RECORD, "--out", str(work / "ray"), *ray_flags)
        logs = sorted((work / "local").glob("*.mcap"))
        many = work / "many"
        many.mkdir()
        for k in range(EVAL_LOGS):
            os.link(logs[k % len(logs)], many / f"log{k:03d}.mcap")
        names = [str(p) for p in sorted(many.glob("*.mcap"))]
        e_local = _timed("eval", *names, "--workers", "2")
        e_ray = _timed("eval", *names, *ray_flags)
    finally:
        _stop(head)
        shutil.rmtree(work, ignore_errors=True)
    return {
        "ray_record_local_episodes_per_s": (EPISODES / t_local, "episodes/s"),
        "ray_record_ray_episodes_per_s": (EPISODES / t_ray, "episodes/s"),
        "ray_record_ray_over_local_time": (t_ray / t_local, "x (overhead on 2 cores)"),
        "ray_eval_local_logs_per_s": (EVAL_LOGS / e_local, "logs/s"),
        "ray_eval_ray_logs_per_s": (EVAL_LOGS / e_ray, "logs/s"),
        "ray_eval_ray_over_local_time": (e_ray / e_local, "x (overhead on 2 cores)"),
    }


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    from bench.common import save

    save(run())
