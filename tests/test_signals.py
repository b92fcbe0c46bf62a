"""Signals: Ctrl-C and kill -INT / -TERM of the parent stop every worker, finish each log in
progress as interrupted, print no traceback and exit 130."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from doraemon_replay.log.doctor import check
from doraemon_replay.log.reader import EpisodeLog

ROOT = Path(__file__).resolve().parents[1]


def _start(out: Path, workers: int) -> subprocess.Popen:
    args = [sys.executable, "-m", "doraemon_replay.cli.main", "record", "--house-seed", "3",
            "--episodes", "4", "--max-steps", "200", "--workers", str(workers), "--out", str(out),
            "--set", "sim.width=160", "--set", "sim.height=90",
            "--set", "stop.consecutive_votes=99"]  # never stops on its own in time
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=ROOT, start_new_session=True)


def _wait_for_partials(out: Path, n: int, proc: subprocess.Popen, timeout: float = 600) -> None:
    """Until ``n`` logs are in progress with at least a few steps written each."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        parts = list(out.glob("*.mcap.partial"))
        if len(parts) >= n and all(p.stat().st_size > 200_000 for p in parts):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.5)
    proc.kill()
    pytest.fail("the recorder never got going")


@pytest.mark.parametrize("workers, target, sig", [
    (2, "parent", signal.SIGINT), (2, "parent", signal.SIGTERM), (2, "group", signal.SIGINT),
    (1, "parent", signal.SIGTERM),
], ids=["workers2-kill-INT-parent", "workers2-kill-TERM-parent", "workers2-ctrl-c",
        "workers1-kill-TERM"])
def test_a_signal_stops_every_worker_and_finishes_their_logs(tmp_path, workers, target, sig):
    out = tmp_path / "logs"
    proc = _start(out, workers)
    try:
        _wait_for_partials(out, workers, proc)
        if target == "group":
            os.killpg(proc.pid, sig)  # what the terminal does on Ctrl-C
        else:
            os.kill(proc.pid, sig)
        _, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert "interrupted" in stderr
    logs = sorted(out.glob("*.mcap"))
    assert len(logs) == workers  # the episodes in progress, nothing started after the signal
    assert list(out.glob("*.partial")) == [] and list(out.glob("*.claim")) == []
    for log in logs:
        with EpisodeLog(log) as opened:
            episode = opened.episode()
        assert episode["stop_reason"] == "interrupted" and episode["interrupted"] is True
        assert check(log).status == "interrupted" and log.name.endswith(".interrupted.mcap")
    # No worker is left behind.
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.2)
    pytest.fail("a worker outlived the recorder")
