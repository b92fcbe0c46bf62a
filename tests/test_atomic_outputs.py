"""Atomic writes and episode claims: a failed run leaves only NAME.mcap.partial, a re-run
records the episode again, and concurrent runs into one folder each finish their own."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.errors import ServiceError
from doraemon_replay.files.outputs import Claim, Holder, atomic_output, claim, partial_path
from doraemon_replay.log.doctor import check, recover
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.writer import LogWriter
from doraemon_replay.vlm.standin import StandinVlm

ROOT = Path(__file__).resolve().parents[1]
RECORD = ["record", "--house-seed", "3", "--max-steps", "3", "--set", "sim.width=160",
          "--set", "sim.height=90"]


class FailingVlm(StandinVlm):
    """The stand-in, until its ``after``-th answer: then the service (or the code) fails."""

    def __init__(self, after: int, exc: BaseException) -> None:
        super().__init__()
        self.after, self.exc, self.calls = after, exc, 0

    def generate(self, request):  # type: ignore[no-untyped-def]
        self.calls += 1
        if self.calls > self.after:
            raise self.exc
        return super().generate(request)


def _fail_with(monkeypatch: pytest.MonkeyPatch, exc: BaseException, after: int = 3) -> None:
    import recorders.sim_record as sim_record

    monkeypatch.setattr(sim_record, "make_backend", lambda *a, **k: FailingVlm(after, exc))


@pytest.mark.parametrize("exc, code", [(ServiceError("the VLM is unreachable"), 4),
                                       (RuntimeError("a bug"), 70)])
def test_a_failed_record_leaves_only_the_partial_and_a_rerun_records_it(
        tmp_path, monkeypatch, capsys, exc, code):
    out = tmp_path / "logs"
    with monkeypatch.context() as m:
        _fail_with(m, exc)
        assert main([*RECORD, "--episodes", "1", "--out", str(out)]) == code
    assert list(out.glob("*.mcap")) == []
    [partial] = list(out.glob("*.mcap.partial"))
    assert list(out.glob("*.claim")) == []  # the claim went with the failed run
    # The partial is visible and doctor reads it.
    assert check(partial).status == "damaged"
    capsys.readouterr()
    assert main([*RECORD, "--episodes", "1", "--out", str(out)]) == 0
    assert "skip" not in capsys.readouterr().out
    [log] = list(out.glob("*.mcap"))
    assert log.name + ".partial" == partial.name and not partial.exists()
    assert check(log).status == "healthy"


def test_the_partial_of_a_failed_run_is_salvageable(tmp_path, monkeypatch):
    out = tmp_path / "logs"
    _fail_with(monkeypatch, ServiceError("gone"), after=6)
    assert main([*RECORD, "--max-steps", "8", "--episodes", "1", "--out", str(out)]) == 4
    [partial] = list(out.glob("*.mcap.partial"))
    steps, lacks = recover(partial, tmp_path / "salvaged.mcap")
    assert steps >= 1 and lacks == ["episode record"]
    assert check(tmp_path / "salvaged.mcap").status == "healthy"


def test_a_log_in_progress_is_only_a_partial_and_is_renamed_when_closed(tmp_path):
    path = tmp_path / "x.mcap"
    writer = LogWriter(path, {"schema_version": "1.0"})
    writer.end_step()
    assert not path.exists() and partial_path(path).exists()
    writer.close()
    assert path.exists() and not partial_path(path).exists()
    with pytest.raises(Exception) as exc:
        LogWriter(path, {"schema_version": "1.0"})
    assert "exists" in str(exc.value) and getattr(exc.value, "exit_code", None) == 3


def test_an_interrupted_episode_is_renamed_and_marked(tmp_path, monkeypatch):
    out = tmp_path / "logs"
    _fail_with(monkeypatch, KeyboardInterrupt(), after=4)
    assert main([*RECORD, "--max-steps", "8", "--episodes", "2", "--out", str(out)]) == 130
    [log] = list(out.glob("*.mcap"))
    assert list(out.glob("*.partial")) == [] and list(out.glob("*.claim")) == []
    with EpisodeLog(log) as opened:
        assert opened.episode().interrupted is True


def _sleeper() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])


def _write_claim(target: Path, pid: int) -> Path:
    from doraemon_replay.files.outputs import _start_time

    file = target.with_name(target.name + ".claim")
    file.write_text(json.dumps({"pid": pid, "host": socket.gethostname(),
                                "start": _start_time(pid)}))
    return file


def _planned(out: Path, index: int) -> Path:
    from doraemon_replay.config import Config, apply_overrides
    from recorders.sim_record import RecordJob, planned_path

    # The config RECORD makes (its --max-steps and sizes): the log name carries its digest.
    config = apply_overrides(Config(), ["sim.width=160", "sim.height=90", "sim.max_steps=3"])
    return planned_path(RecordJob(3, index, str(out), config.to_dict()))


def test_a_live_claim_is_left_alone_and_the_other_episodes_are_recorded(tmp_path, capsys):
    out = tmp_path / "logs"
    out.mkdir()
    other = _sleeper()
    try:
        claimed = _planned(out, 1)
        file = _write_claim(claimed, other.pid)
        held = claim(claimed)
        assert isinstance(held, Holder) and held.live and held.pid == other.pid
        assert main([*RECORD, "--episodes", "3", "--out", str(out)]) == 0
        printed = capsys.readouterr().out
        assert f"being recorded by pid {other.pid}" in printed
        assert sorted(p.name for p in out.glob("*.mcap")) == sorted(
            _planned(out, i).name for i in (0, 2))
        assert file.exists()  # another run's claim is never removed
    finally:
        other.kill()
        other.wait()


def test_a_claim_whose_process_is_gone_never_blocks_a_rerun(tmp_path):
    out = tmp_path / "logs"
    out.mkdir()
    dead = _sleeper()
    dead.kill()
    dead.wait()
    target = _planned(out, 0)
    _write_claim(target, dead.pid)
    partial_path(target).write_bytes(b"\x89MCAP0\r\n half a log")  # the dead run's write
    assert main([*RECORD, "--episodes", "1", "--out", str(out)]) == 0
    assert check(target).status == "healthy"
    assert list(out.glob("*.claim")) == [] and list(out.glob("*.partial")) == []
    # A claim file cut short by a crash (not even JSON) is stale too.
    target.with_name(target.name + ".claim").write_text("{")
    got = claim(target)
    assert isinstance(got, Claim)
    got.release()


def test_two_record_runs_into_one_folder_each_finish_their_own(tmp_path):
    out = tmp_path / "logs"
    args = [sys.executable, "-m", "doraemon_replay.cli.main", *RECORD, "--max-steps", "2",
            "--episodes", "4", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    runs = [subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             env=env, cwd=ROOT) for _ in range(2)]
    results = [p.communicate(timeout=600) for p in runs]
    for p, (_, err) in zip(runs, results, strict=True):
        assert p.returncode == 0, err
        assert "Traceback" not in err and "FileExistsError" not in err
    logs = sorted(out.glob("*.mcap"))
    assert len(logs) == 4 and all(check(p).status == "healthy" for p in logs)
    assert list(out.glob("*.partial")) == [] and list(out.glob("*.claim")) == []
    recorded = [line for stdout, _ in results for line in stdout.splitlines()
                if line.startswith("house") and " -> " in line]
    assert len(recorded) == 4  # every episode recorded once, by one of the two runs


def test_atomic_output_removes_a_failed_write(tmp_path):
    target = tmp_path / "sub" / "table.csv"
    with pytest.raises(RuntimeError):
        with atomic_output(target) as part:
            part.write_text("half")
            raise RuntimeError("crash")
    assert not target.exists() and not partial_path(target).exists()
    with atomic_output(target) as part:
        part.write_text("whole")
    assert target.read_text() == "whole" and not partial_path(target).exists()


def test_claims_are_released_and_retaken(tmp_path):
    target = tmp_path / "x.mcap"
    first = claim(target)
    assert isinstance(first, Claim)
    again = claim(target)
    assert isinstance(again, Holder) and again.live and again.pid == os.getpid()
    first.release()
    second = claim(target)
    assert isinstance(second, Claim)
    second.release()
    assert not list(tmp_path.iterdir())


def test_a_staging_name_is_never_an_input_or_an_earlier_file(tmp_path):
    """Issue 30, finding 4: ``NAME.partial`` may be the very log being read (or a partial an
    earlier run left): atomic_output stages beside it; a writer that stages at NAME.partial
    itself (the log writer) is refused."""
    from doraemon_replay.errors import InputError
    from doraemon_replay.files.outputs import check_output

    final = tmp_path / "X.mcap"
    taken = partial_path(final)
    taken.write_bytes(b"the input")
    with atomic_output(final, inputs=[taken]) as part:
        assert part != taken and part.name.endswith(".partial") and part.exists()
        part.write_bytes(b"new")
    assert final.read_bytes() == b"new" and taken.read_bytes() == b"the input"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["X.mcap", "X.mcap.partial"]
    (tmp_path / "Y.mcap.partial").write_bytes(b"y")
    with pytest.raises(InputError, match="which is an input"):
        check_output(tmp_path / "Y.mcap", force=True, inputs=[tmp_path / "Y.mcap.partial"])
    # A FIFO at the staging name is never opened (it would block): the next name is used.
    os.mkfifo(partial_path(tmp_path / "Z.json"))
    with atomic_output(tmp_path / "Z.json") as part:
        part.write_bytes(b"{}")
    assert (tmp_path / "Z.json").read_bytes() == b"{}"
