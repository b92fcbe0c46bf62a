"""Interrupted is not finished (issue 30, finding 6).

An episode stopped by Ctrl-C is kept as NAME.interrupted.mcap; a re-run of the
same record command records NAME.mcap again (an interrupted NAME.mcap from an
older toolkit is moved aside first, never deleted); doctor reports it as
interrupted; eval leaves it out of SR/SPL, says so, and counts it with
--include-interrupted. A complete log is never touched.
"""

from __future__ import annotations

import json
import shutil

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.reader import EpisodeLog
from tests.test_atomic_outputs import RECORD, _fail_with

CMD = [*RECORD, "--max-steps", "4", "--episodes", "1"]


def _rows(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, list[dict], str]:
    capsys.readouterr()
    code = main(["eval", *argv, "--json"])
    out = capsys.readouterr()
    return code, json.loads(out.out) if out.out.strip() else [], out.err


@pytest.fixture(scope="module")
def stopped(tmp_path_factory: pytest.TempPathFactory):
    """A folder where the one episode was interrupted, then recorded again by a re-run."""
    out = tmp_path_factory.mktemp("interrupted") / "logs"
    with pytest.MonkeyPatch.context() as m:
        _fail_with(m, KeyboardInterrupt(), after=3)
        assert main([*CMD, "--out", str(out)]) == 130
    [kept] = list(out.glob("*.mcap"))
    first = kept.read_bytes()
    assert main([*CMD, "--out", str(out)]) == 0  # the same command again
    return out, kept, first


def test_the_interrupted_episode_is_kept_by_name_and_recorded_again(stopped):
    out, kept, first = stopped
    assert kept.name.endswith(".interrupted.mcap")
    assert kept.read_bytes() == first  # kept as it was
    done = out / kept.name.replace(".interrupted.mcap", ".mcap")
    with EpisodeLog(done) as log:
        assert log.episode().interrupted is False and log.episode().steps >= 1
    with EpisodeLog(kept) as log:
        assert log.episode().interrupted is True


def test_doctor_reports_it_as_interrupted(stopped, capsys):
    _, kept, _ = stopped
    capsys.readouterr()
    assert main(["doctor", str(kept)]) == 1
    out = capsys.readouterr().out
    assert "INTERRUPTED" in out and "--include-interrupted" in out


def test_eval_leaves_it_out_and_says_so_unless_asked(stopped, capsys):
    out, kept, _ = stopped
    logs = sorted(str(p) for p in out.glob("*.mcap"))
    code, rows, err = _rows(capsys, *logs)
    assert code == 0 and len(rows) == 1 and rows[0]["stop_reason"] != "interrupted"
    assert "left out 1 interrupted episode" in err
    code, rows, err = _rows(capsys, *logs, "--include-interrupted")
    assert code == 0 and len(rows) == 2 and "left out" not in err
    assert main(["eval", str(kept)]) == 3  # nothing else to evaluate: said, not a table of 0


def test_an_old_interrupted_log_under_the_final_name_is_moved_aside_and_recorded(
        stopped, tmp_path, capsys):
    _, kept, first = stopped
    out = tmp_path / "logs"
    out.mkdir()
    final = out / kept.name.replace(".interrupted.mcap", ".mcap")
    shutil.copy(kept, final)  # as an older toolkit published it
    capsys.readouterr()
    assert main([*CMD, "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "is an interrupted episode: kept as" in said and "skip" not in said
    assert (out / kept.name).read_bytes() == first
    with EpisodeLog(final) as log:
        assert log.episode().interrupted is False
    # A second interruption never replaces the first kept copy.
    final.rename(final.with_name("done.mcap.bak"))
    shutil.copy(kept, final)
    assert main([*CMD, "--out", str(out)]) == 0
    second = out / kept.name.replace(".interrupted.mcap", ".interrupted-2.mcap")
    assert second.read_bytes() == first and (out / kept.name).read_bytes() == first


def test_a_complete_log_is_never_touched(stopped, capsys):
    out, kept, _ = stopped
    done = out / kept.name.replace(".interrupted.mcap", ".mcap")
    before = done.read_bytes()
    capsys.readouterr()
    assert main([*CMD, "--out", str(out)]) == 0
    assert "skip" in capsys.readouterr().out and done.read_bytes() == before
