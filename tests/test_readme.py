"""Every command in the README and the docs runs as written.

The fenced blocks marked ``<!-- runnable -->`` run, in order, in a fresh folder beside the
golden logs (``fixtures/``), with ``doraemon`` on PATH (``<!-- runnable: NAME -->``: with the
sample bag NAME too, where it is there); the ``text`` block after one holds
lines its output must contain (``...`` stands for anything). Every other ``doraemon`` line in
a ``bash`` block of README.md or docs/ is parsed by the CLI's own parser (verbs, flags and
their values), and every ``make`` target it names exists; so is every command written inline in their prose.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from doraemon_replay.cli.main import build_parser
from tests.conftest import SHARED

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FENCE = re.compile(r"^(<!-- runnable(?:: ([\w.-]+))? -->\n)?```(\w+)\n(.*?)^```\n", re.M | re.S)
# The sample bags beside the checkout (tests/test_ros2.py reads them too): a block marked
# `<!-- runnable: NAME -->` runs with NAME from there, and is passed over where it is absent.
SAMPLES = SHARED / "data" / "ros2"


def blocks(text: str) -> list[tuple[bool, str, str, int]]:
    """(runnable, language, body, end offset) of each fenced block."""
    return [(bool(m.group(1)), m.group(3), m.group(4), m.end()) for m in FENCE.finditer(text)]


def needs(text: str) -> dict[int, str]:
    """The sample file each runnable block needs, by the block's end offset."""
    return {m.end(): m.group(2) for m in FENCE.finditer(text) if m.group(2)}


def shown_output(text: str, end: int) -> list[str]:
    """The lines of the ``text`` block right after offset ``end`` (blank lines between)."""
    m = re.compile(r"\s*```text\n(.*?)^```\n", re.M | re.S).match(text, end)
    return [line.rstrip() for line in m.group(1).splitlines() if line.strip()] if m else []


def commands(body: str) -> list[list[str]]:
    """Each command line of a bash block as words: continuations joined, comments, leading
    ``VAR=value`` assignments and ``cd ... &&`` prefixes dropped; split at ``&&``, ``;``, ``|``."""
    out = []
    for line in body.replace("\\\n", " ").splitlines():
        try:
            words = shlex.split(line, comments=True)
        except ValueError as exc:
            raise AssertionError(f"not a shell line: {line!r} ({exc})") from None
        part: list[str] = []
        for w in [*words, "&&"]:
            if w in ("&&", ";", "|", "||"):
                while part and re.match(r"^[A-Z_][A-Z0-9_]*=", part[0]):
                    part.pop(0)
                if part:
                    out.append(part)
                part = []
            else:
                part.append(w)
    return out


def documents() -> list[Path]:
    return [README, *sorted(p for p in (ROOT / "docs").rglob("*.md") if "node_modules" not in p.parts)]


def test_readme_is_a_front_door() -> None:
    text = README.read_text()
    assert len(text.splitlines()) <= 300
    runnable = [b for b in blocks(text) if b[0]]
    assert len(runnable) >= 5, "the quickstarts' blocks are marked runnable"
    for word in ("make demo", "make test", "standin:<profile>", "RAY_AUTH_TOKEN", "#when=step@",
                 "requirements/dev.lock", "make test-latest", "x86-64", "127.0.0.1"):
        assert word in text, word
    assert "oracle" not in text, "the stand-in is 'standin'; 'oracle' is the old name"


def _parse(words: list[str], where: str) -> None:
    parser = build_parser()
    try:
        parser.parse_args(words[1:])
    except SystemExit as exc:
        assert not exc.code, f"{where}: {shlex.join(words)} is refused by the CLI's parser"


@pytest.mark.parametrize("doc", documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_doraemon_line_parses_and_every_make_target_exists(doc: Path) -> None:
    targets = set(re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), flags=re.M))
    for _, lang, body, _ in blocks(doc.read_text()):
        if lang not in ("bash", "sh"):
            continue
        for words in commands(body):
            where = f"{doc.relative_to(ROOT)}"
            if words[0] == "doraemon":
                _parse(words, where)
            elif words[0] == "make":
                missing = [t for t in words[1:] if not t.startswith("-") and "=" not in t
                           and t not in targets]
                assert not missing, f"{where}: make {missing} is no Makefile target"


def test_the_parser_check_catches_a_wrong_flag() -> None:
    (cmd,) = commands("doraemon replay logs/*.mcap --junitt x.xml   # a typo\n")
    with pytest.raises(AssertionError, match="refused"):
        _parse(cmd, "README.md")
    assert commands("GEMINI_API_KEY=... doraemon record --out a/ \\\n  --vlm gemini\n") == [
        ["doraemon", "record", "--out", "a/", "--vlm", "gemini"]]


@pytest.mark.parametrize("doc", documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_inline_doraemon_command_parses(doc: Path) -> None:
    """A command written inline (`doraemon view LOG --save ep.rrd`), not a bare verb's name
    (`doraemon eval`) or an elided one (`doraemon ... --ray-address`)."""
    prose = FENCE.sub("", doc.read_text()).replace("\n", " ")
    for m in re.finditer(r"`(doraemon [^`]+)`", prose):
        words = shlex.split(m.group(1))
        if len(words) > 2 and "..." not in words:
            _parse(words, f"{doc.relative_to(ROOT)} (inline)")


def _matches(want: str, lines: list[str]) -> bool:
    pattern = ".*".join(re.escape(part.strip()) for part in want.split("..."))
    return any(re.search(pattern, line) for line in lines)


def test_the_runnable_blocks_run_and_print_what_the_readme_shows(tmp_path: Path) -> None:
    text = README.read_text()
    (tmp_path / "fixtures").symlink_to(ROOT / "fixtures")
    bindir = tmp_path / ".bin"
    bindir.mkdir()
    shim = bindir / "doraemon"
    shim.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m doraemon_replay.cli.main "$@"\n')
    shim.chmod(0o755)
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ['PATH']}",
           "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1", "RERUN_TELEMETRY_ENABLED": "false"}
    ran = 0
    for runnable, lang, body, end in blocks(text):
        if not runnable:
            continue
        sample = needs(text).get(end)
        if sample:
            if not (SAMPLES / sample).is_file():
                continue  # the sample bag is not beside this checkout
            (tmp_path / sample).symlink_to(SAMPLES / sample)
        ran += 1
        argv = ["bash", "-euo", "pipefail", "-c", body] if lang == "bash" else [sys.executable, "-c", body]
        res = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                             timeout=300)
        printed = res.stdout + res.stderr
        assert res.returncode == 0, f"README block failed ({res.returncode}):\n{body}\n{printed}"
        lines = [line.rstrip() for line in re.split(r"[\r\n]", printed)]
        for want in shown_output(text, end):
            if want.strip() != "...":
                assert _matches(want, lines), f"README shows {want!r}, the block printed:\n{printed}"
    assert ran >= 5
