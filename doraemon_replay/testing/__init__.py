"""Golden-log assertions for users' own tests.

Example:

    from doraemon_replay.testing import assert_replays

    def test_my_agent_still_decides_the_same():
        assert_replays("goldens/house3_ep001_seed5127529666979967580.mcap")

:func:`assert_replays` replays a log strictly (every VLM answer and
embedding from the log, every decision compared) and raises
:class:`GoldenDiverged`, an ``AssertionError`` whose message is the
first-divergence report, when today's code decides differently. The replay
engine is imported on the first call, so importing this module stays cheap.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from doraemon_replay.replay.strict import ReplayReport

REFRESH_HINT = ("if the change is intended, re-record the goldens on purpose: "
                "doraemon golden refresh DIR (then --accept)")


class GoldenDiverged(AssertionError):
    """Today's code decides differently from a golden log; ``str()`` is the report."""

    def __init__(self, report: ReplayReport) -> None:
        super().__init__(divergence_text(report))
        self.report = report


def divergence_text(report: ReplayReport) -> str:
    """The report a failing golden shows: where, what differs, and what to do."""
    if report.first is None:
        return f"{report.path}: all {report.steps} steps match"
    n = report.matched
    # The divergence first: pytest's short summary and CI reporters show the first line.
    return (f"{report.first.describe()}\n{report.path}: {n} step{'' if n == 1 else 's'} matched "
            f"before this one; {REFRESH_HINT}")


def assert_replays(path: str | Path, *, tolerance: float = 0.0) -> ReplayReport:
    """Replay ``path`` strictly; raise :class:`GoldenDiverged` at the first divergent step.

    An unreadable or foreign log raises the toolkit's own error (a
    :class:`~doraemon_replay.errors.DoraemonError` naming the file). Returns the
    report of a log that matches in every step.
    """
    __tracebackhide__ = True  # pytest shows the caller's line, not this one
    from doraemon_replay.errors import InputError
    from doraemon_replay.replay.strict import replay_log

    report = replay_log(path, tolerance=tolerance)
    if report.first is not None:
        raise GoldenDiverged(report)
    if report.steps == 0:
        raise InputError(f"{path}: the log holds no steps to replay; record it again")
    return report
