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
        assert episode.stop_reason == "interrupted" and episode.interrupted is True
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


GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


def _catches(pid: int, sig: int) -> bool:
    """Whether process ``pid`` has a handler of its own for ``sig`` (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    return False


def _verb(verb: str, tmp: Path) -> list[str]:
    if verb.startswith("record"):
        workers = verb.removeprefix("record-workers") if verb != "record" else "1"
        return ["record", "--house-seed", "3", "--episodes", "2", "--max-steps", "50",
                "--workers", workers, "--out", str(tmp / "logs"), "--set", "sim.width=160",
                "--set", "sim.height=90"]
    return [verb, *map(str, GOLDEN)]


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
@pytest.mark.parametrize("after", [0.0, 0.3], ids=["at-once", "0.3s"])
@pytest.mark.parametrize("verb", ["record", "record-workers2", "eval", "replay"])
def test_a_signal_in_a_verbs_first_moments_is_interrupted(tmp_path, verb, after, sig):
    """Finding 18 (issue 30): SIGTERM in the first half second exited 143 (the handler came
    late, after the imports). Now the CLI's first act installs it: 130, one line, no
    traceback, whenever the signal comes. ``at-once`` is the moment the handler is there
    (or 0.5 s, should it never come)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen([sys.executable, "-m", "doraemon_replay.cli.main",
                             *_verb(verb, tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        deadline = time.monotonic() + 0.5
        while not _catches(proc.pid, signal.SIGTERM) and time.monotonic() < deadline:
            time.sleep(0.002)
        time.sleep(after)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, (proc.returncode, stderr)
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert "interrupted" in stderr
    assert list(tmp_path.rglob("*.partial")) == []


def _wrapped_interrupt() -> None:
    """A KeyboardInterrupt raised in a ctypes argument converter, as PyOpenGL's EGL handles
    convert in Python: ctypes turns it into ArgumentError("argument 1: KeyboardInterrupt")."""
    import ctypes

    class Converter:
        @classmethod
        def from_param(cls, value: object) -> object:
            raise KeyboardInterrupt

    fn = ctypes.CDLL(None).abs
    fn.argtypes = [Converter]
    fn(1)


def test_a_keyboard_interrupt_wrapped_by_ctypes_is_interrupted(monkeypatch, capsys):
    """Finding 21 (issue 30): a Ctrl-C during a ctypes call ended in 'internal error:
    ArgumentError: argument 1: KeyboardInterrupt' (exit 70). It is 130, in the CLI and in a
    worker's task."""
    import ctypes

    from doraemon_replay.cli import main as cli
    from doraemon_replay.runtime import executor, interrupts

    with pytest.raises(ctypes.ArgumentError) as exc:
        _wrapped_interrupt()
    assert interrupts.is_interrupt(exc.value)
    assert not interrupts.is_interrupt(ValueError("argument 1: KeyboardInterrupt"))

    def run(args: object) -> int:
        _wrapped_interrupt()
        return 0

    monkeypatch.setattr(cli, "build_parser", lambda: _Parser(run))
    assert cli.main(["record"]) == 130
    err = capsys.readouterr().err
    assert err.strip() == "doraemon record: interrupted", err
    result = executor._Task(lambda item: _wrapped_interrupt())(0)
    assert isinstance(result, executor._Interrupted) and result.started


class _Parser:
    """A stand-in parser whose one verb is ``run``."""

    def __init__(self, run: object) -> None:
        self.run = run

    def parse_args(self, argv: list[str]) -> object:
        import argparse

        return argparse.Namespace(verb=argv[0], _run=self.run, debug=False)


def test_a_stop_never_raises_inside_a_ctypes_call(monkeypatch):
    """Finding 21, the cause: the stop's handler defers while ctypes or PyOpenGL code runs
    (raising there is what ctypes wraps), and the signal comes again a moment later."""
    import ctypes

    from doraemon_replay.runtime import interrupts

    caught: list[BaseException] = []
    # A converter as PyOpenGL's EGL handles have (OpenGL._opaque), run as that package's
    # code: the stop arrives while ctypes converts the argument.
    space: dict[str, object] = {"__name__": "OpenGL._interrupt_test", "ctypes": ctypes,
                                "os": os, "signal": signal}
    exec(compile(
        "class Converter:\n"
        "    @classmethod\n"
        "    def from_param(cls, value):\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "        return ctypes.c_long(value)\n", "<OpenGL._opaque-like>", "exec"), space)
    Converter = space["Converter"]

    fn = ctypes.CDLL(None).labs
    fn.argtypes, fn.restype = [Converter], ctypes.c_long
    previous = signal.signal(signal.SIGTERM, interrupts.raise_interrupt)
    try:
        try:
            fn(5)
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:  # the deferred delivery arrives here
                time.sleep(0.001)
        except BaseException as exc:  # what the handler raised, whatever it is
            caught.append(exc)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert len(caught) == 1 and type(caught[0]) is KeyboardInterrupt, caught


def test_a_stop_never_raises_inside_an_import(tmp_path, monkeypatch):
    """An interrupt in the middle of an import waits for the import to finish: a module is
    never left half made, and CPython's 'unhandled KeyboardInterrupt' note (set when one
    passes through a C extension's own Python code) cannot turn exit 130 into a SIGINT death."""
    from doraemon_replay.runtime import interrupts

    (tmp_path / "interrupted_import.py").write_text(
        "import os, signal\n"
        "os.kill(os.getpid(), signal.SIGTERM)\n"
        "total = sum(range(200_000))\n"
        "DONE = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    caught: list[BaseException] = []
    previous = signal.signal(signal.SIGTERM, interrupts.raise_interrupt)
    try:
        try:
            import interrupted_import  # noqa: F401
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                time.sleep(0.001)
        except BaseException as exc:  # what the handler raised, whatever it is
            caught.append(exc)
    finally:
        signal.signal(signal.SIGTERM, previous)
        sys.modules.pop("interrupted_import", None)
    assert len(caught) == 1 and type(caught[0]) is KeyboardInterrupt, caught
    assert caught[0].__traceback__ is not None
    frames = [f.f_code.co_filename for f, _ in __import__("traceback").walk_tb(
        caught[0].__traceback__)]
    assert not any("interrupted_import" in f for f in frames), frames  # raised after it


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


@pytest.mark.skipif(not Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").exists(),
                    reason="needs Linux /proc/PID/task/PID/children")
@pytest.mark.parametrize("target", ["group", "parent"])
def test_a_signal_while_the_workers_start_is_interrupted(tmp_path, target):
    """Finding 21's neighbour: Ctrl-C (or the parent's stop) reaching a worker whose
    interpreter was still starting killed it, and the broken pool was exit 70. Workers now
    start with the signals held back until their handlers are in place."""
    out = tmp_path / "logs"
    proc = _start(out, 2)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:  # the pool's workers (and the resource tracker)
            if len(_children(proc.pid)) >= 3:
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.005)
        if target == "group":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            os.kill(proc.pid, signal.SIGTERM)
        _, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, (proc.returncode, stderr)
    assert "Traceback" not in stderr and "internal error" not in stderr, stderr
    assert list(out.glob("*.partial")) == []
