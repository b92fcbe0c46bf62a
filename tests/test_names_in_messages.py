"""Names in messages are escaped: no control character of a file name reaches standard
output or standard error raw (issue 30, finding 9).

A name holding ``\\n::warning file=x::pwn`` printed raw starts a line that GitHub Actions
reads as a workflow command; a carriage return or an escape sequence rewrites the terminal.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from doraemon_replay.cli.printable import EscapingStream, shown

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))
HOSTILE = "ep\n::warning file=x::pwn\r\x1b[31m\x07\t\x7f\x9b\u2028 end"
# What may reach a stream raw: text and newlines (a progress bar's leading \r is not used here).
RAW_CONTROL = re.compile("[\x00-\x09\x0b-\x1f\x7f-\x9f\u2028\u2029]")


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run([sys.executable, "-m", "doraemon_replay.cli.main", *args],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)


@pytest.fixture()
def hostile(tmp_path: Path) -> dict[str, Path]:
    """A good log, a file that is no log and a folder, each named with control characters."""
    good = tmp_path / f"{HOSTILE}.mcap"
    shutil.copyfile(GOLDEN[0], good)
    bad = tmp_path / f"bad {HOSTILE}.mcap"
    bad.write_bytes(b"not a log at all\n" * 10)
    folder = tmp_path / f"out {HOSTILE}"
    return {"good": good, "bad": bad, "folder": folder, "missing": tmp_path / f"no {HOSTILE}"}


VERBS = {
    "replay": lambda h: ["replay", h["good"], h["bad"]],
    "replay-one-bad": lambda h: ["replay", h["bad"]],
    "doctor": lambda h: ["doctor", h["good"], h["bad"]],
    "doctor-missing": lambda h: ["doctor", h["missing"]],
    "eval": lambda h: ["eval", h["good"], h["bad"]],
    "eval-csv": lambda h: ["eval", h["good"], "--csv", h["folder"] / f"{HOSTILE}.csv"],
    "whatif": lambda h: ["whatif", h["good"], h["bad"], "--set", "stuck.window=5"],
    "cache-export": lambda h: ["cache", "export", h["good"], "--out",
                               h["folder"] / f"{HOSTILE}.jsonl"],
    "view-save": lambda h: ["view", h["good"], "--save", h["folder"] / f"{HOSTILE}.rrd"],
    "agent-pass": lambda h: ["agent-pass", h["good"], "--out", h["folder"] / f"{HOSTILE}.mcap"],
    "sim": lambda h: ["sim", "--house-seed", "3", "--set", "sim.width=160", "--out",
                      h["folder"] / f"{HOSTILE}.png"],
    "usage-error": lambda h: ["replay", h["good"], "--tolerance", HOSTILE],
    "record-out-is-a-file": lambda h: ["record", "--house-seed", "3", "--episodes", "1",
                                       "--out", h["bad"]],
}


@pytest.mark.parametrize("verb", list(VERBS))
def test_no_control_character_of_a_name_reaches_the_streams_raw(hostile, verb):
    if verb in ("eval-csv", "cache-export", "view-save", "agent-pass", "sim"):
        hostile["folder"].mkdir()
    proc = _cli(*map(str, VERBS[verb](hostile)))
    for name, text in (("stdout", proc.stdout), ("stderr", proc.stderr)):
        raw = RAW_CONTROL.findall(text)
        assert not raw, (verb, name, raw, text)
        lines = text.splitlines()
        assert not [ln for ln in lines if ln.lstrip().startswith("::")], (verb, name, text)
    both = proc.stdout + proc.stderr
    assert "ep\\n::warning file=x::pwn\\r\\x1b[31m\\x07\\t" in both, (verb, both)  # named, escaped
    assert "Traceback" not in both and proc.returncode != 70, (verb, proc.returncode, both)


def test_shown_escapes_as_repr_does_and_keeps_the_rest():
    assert shown("a\nb\r\x1b[0m\t\x00\x7f\x85\u2028é ✓") == \
        "a\\nb\\r\\x1b[0m\\t\\x00\\x7f\\x85\\u2028é ✓"
    assert shown(os.fsdecode(b"bad\xffbyte")) == "bad\\udcffbyte"  # an undecodable byte
    assert shown(Path("/tmp/x\ny")) == "/tmp/x\\ny"


def test_the_streams_keep_layout_and_a_progress_bars_carriage_return():
    written: list[str] = []

    class Sink:
        def write(self, text: str) -> int:
            written.append(text)
            return len(text)

    stream = EscapingStream(Sink())
    assert stream.write("table\n  row 1\n") == len("table\n  row 1\n")
    stream.write("\r record:  50%|#####     | 1/2")
    stream.write("name \x1b]0;title\x07 \r\t")
    assert written == ["table\n  row 1\n", "\r record:  50%|#####     | 1/2",
                       "name \\x1b]0;title\\x07 \\r\\t"]
