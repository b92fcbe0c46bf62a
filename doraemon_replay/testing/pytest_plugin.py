"""The pytest plugin: every golden log in a folder becomes a test that replays it strictly.

Example:

    pytest --doraemon-golden goldens/                 # each goldens/*.mcap is one test
    pytest --doraemon-golden goldens/ -k house3 -n 2  # select by log name; pytest-xdist

or, in ``pyproject.toml``, a folder collected whenever pytest runs without
path arguments (like ``testpaths``; relative to the ini file) or with a path
that holds it::

    [tool.pytest.ini_options]
    doraemon_golden = ["goldens"]

The package registers this module through its ``pytest11`` entry point, so it
loads in every pytest run of the environment: it imports nothing but pytest
until a golden test runs. Only the ``.mcap`` files directly in a golden folder
are collected (``doraemon golden refresh`` stages new logs outside it and
keeps replaced ones under names not ending in ``.mcap``). A folder without a
golden log is a usage error, so a CI job never passes on an empty set. A
divergence fails the test with the first-divergence report as its whole
failure text. Disable the plugin with ``-p no:doraemon_replay.testing.pytest_plugin``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

OPTION = "doraemon_golden"
MARKER = "doraemon_golden"
_DIRS = pytest.StashKey[tuple[Path, ...]]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("doraemon", "doraemon-replay golden logs")
    group.addoption("--doraemon-golden", dest=OPTION, action="append", default=[], metavar="DIR",
                    help="collect each DIR/*.mcap as a test that replays the log strictly "
                         "(repeatable)")
    group.addoption("--doraemon-golden-tolerance", dest="doraemon_golden_tolerance", type=float,
                    default=0.0, metavar="ABS",
                    help="compare floats within this absolute tolerance (default: exactly)")
    parser.addini(OPTION, type="paths", default=[],
                  help="golden-log folders, collected when pytest runs without path arguments "
                       "or with a path that holds them")


def _check(folder: Path) -> None:
    if not folder.is_dir():
        raise pytest.UsageError(f"doraemon golden folder {folder} does not exist; pass an "
                                "existing folder to --doraemon-golden (or fix the doraemon_golden "
                                "ini option)")
    if not any(folder.glob("*.mcap")):
        raise pytest.UsageError(f"doraemon golden folder {folder} holds no .mcap log; record "
                                "goldens into it or remove it from the options")


def _golden_dirs(config: pytest.Config) -> tuple[list[Path], list[Path]]:
    """The folders whose logs are goldens, and those of them to collect as if given as paths."""
    invocation = config.invocation_params.dir
    given = [(invocation / d).resolve() for d in config.getoption(OPTION)]
    ini = [Path(p).resolve() for p in config.getini(OPTION)]
    source = getattr(config, "args_source", None)  # pytest >= 7.3
    no_paths = source is not None and source != pytest.Config.ArgsSource.ARGS
    asked = list(dict.fromkeys(given + (ini if no_paths else [])))
    for folder in asked:  # asked for goldens: an empty or missing folder must not pass silently
        _check(folder)
    return list(dict.fromkeys(given + ini)), asked


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{MARKER}: a golden log replayed strictly "
                                       "(doraemon-replay's pytest plugin)")
    dirs, asked = _golden_dirs(config)
    config.stash[_DIRS] = tuple(dirs)
    known = {Path(a).resolve() for a in config.args}
    for folder in asked:  # collected like a path given on the command line
        if folder not in known:
            config.args.append(str(folder))


def pytest_report_header(config: pytest.Config) -> list[str]:
    dirs = config.stash.get(_DIRS, ())
    return [f"doraemon golden logs: {d} ({len(list(d.glob('*.mcap')))} logs)" for d in dirs
            if d.is_dir()]


def pytest_collect_file(file_path: Path, parent: pytest.Collector) -> pytest.Collector | None:
    if file_path.suffix == ".mcap" and file_path.parent.resolve() in \
            parent.config.stash.get(_DIRS, ()):
        return GoldenLog.from_parent(parent, path=file_path)
    return None


class GoldenLog(pytest.File):
    """One golden log; it holds one test, its strict replay."""

    def collect(self) -> Iterator[pytest.Item]:
        item = GoldenReplay.from_parent(self, name="strict_replay")
        item.add_marker(MARKER)
        yield item


class GoldenReplay(pytest.Item):
    def runtest(self) -> None:
        from doraemon_replay.testing import assert_replays

        assert_replays(self.path, tolerance=self.config.getoption("doraemon_golden_tolerance"))

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException],
                     style: Any = None) -> str | Any:
        from doraemon_replay.errors import DoraemonError
        from doraemon_replay.testing import GoldenDiverged

        if isinstance(excinfo.value, GoldenDiverged):
            return str(excinfo.value)
        if isinstance(excinfo.value, DoraemonError):  # unreadable, foreign, newer: one line
            return f"{self.path}: cannot be replayed: {excinfo.value}"
        return super().repr_failure(excinfo, style=style)

    def reportinfo(self) -> tuple[Path, int | None, str]:
        return self.path, None, f"golden log {self.path.name}"
