"""The Python API for notebooks and scripts: ``import doraemon_replay as dr``.

Every function here is a thin wrapper over the call a CLI verb makes, so a
notebook and the command line give the same tables and reports:

- :func:`open_log` / :func:`open_logs`: the reader every verb opens logs with
  (typed records through ``log.records(StepRecord)``, frames as numpy arrays
  through ``log.frames()``);
- :func:`evaluate`: ``doraemon eval``'s per-episode rows as a pandas
  DataFrame, same columns; :func:`summarise` and :func:`differences` its
  grouped summary with bootstrap intervals (``--by``); :func:`subgoals`
  ``--subgoals``'s per-subgoal table;
- :func:`replay_log`: ``doraemon replay``'s strict replay of one log, its report
  as an object; :func:`whatif`: ``doraemon whatif``;
- :func:`view`: ``doraemon view``'s recording, inline in a notebook through
  Rerun's notebook widget when ``rerun-notebook`` is installed, else written
  to an ``.rrd`` file.

Example:

    import doraemon_replay as dr

    rows = dr.evaluate("fixtures/golden/*.mcap")
    dr.summarise(rows, by=["vlm_backend"])
    report = dr.replay_log("fixtures/golden/house3_ep001_seed5127529666979967580_cfg05f50d82.mcap")
    assert report.ok, report.first.describe()

Nothing here is imported by ``import doraemon_replay``: the package loads this
module on the first use of one of these names.
"""

from __future__ import annotations

import glob
import importlib.util
import warnings
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from doraemon_replay.errors import DoraemonError, InputError, UsageError

if TYPE_CHECKING:
    import pandas as pd

    from doraemon_replay.log.reader import EpisodeLog
    from doraemon_replay.replay.strict import ReplayReport
    from doraemon_replay.replay.whatif import WhatIfReport

PathsLike = str | Path | Iterable[str | Path]
"""One path or glob pattern (``"logs/*.mcap"``), or several."""

DEFAULT_BY: tuple[str, ...] = ("vlm_backend", "config_hash")
"""``doraemon eval``'s default ``--by``."""


def log_paths(paths: PathsLike) -> list[Path]:
    """The files ``paths`` names: each pattern expanded (sorted, as a shell does), each file
    once, in the order given. A pattern that matches nothing is an :class:`InputError`."""
    items = [paths] if isinstance(paths, str | Path) else list(paths)
    out: list[Path] = []
    for item in items:
        text = str(item)
        if glob.has_magic(text):
            found = sorted(glob.glob(text))
            if not found:
                raise InputError(f"{text}: no file matches this pattern")
            out += [Path(p) for p in found]
        else:
            out.append(Path(text))
    seen: set[Path] = set()
    unique = []
    for p in out:
        if p.resolve() not in seen:
            seen.add(p.resolve())
            unique.append(p)
    return unique


def open_log(path: str | Path, *, validate: bool = True) -> EpisodeLog:
    """Open one log as every verb does, checked (:class:`~doraemon_replay.log.reader.EpisodeLog`).

    Use it as a context manager. ``log.meta`` is the typed metadata, ``log.config``
    the recorded configuration, ``log.records(StepRecord)`` the typed step records,
    ``log.frames()`` each step record with its
    :class:`~doraemon_replay.types.Observation` (``rgb`` ``(H, W, 3) uint8``, ``depth``
    ``(H, W) float32`` metres, ``segmentation`` ``(H, W) int32`` or ``None``).
    """
    from doraemon_replay.log.reader import EpisodeLog

    return EpisodeLog(path, validate=validate)


def open_logs(paths: PathsLike, *, validate: bool = True) -> Iterator[EpisodeLog]:
    """Each log ``paths`` names, opened in turn and closed when the loop moves on."""
    for path in log_paths(paths):
        with open_log(path, validate=validate) as log:
            yield log


def _row(job: tuple[str, bool]) -> dict[str, Any]:
    from evaluators.logs import evaluate_row

    path, paper = job
    return evaluate_row(path, paper_aori=paper)[0]


def evaluate(paths: PathsLike, *, paper_aori: bool = True, workers: int = 1,
             strict: bool = True) -> pd.DataFrame:
    """``doraemon eval``'s per-episode table: one row per log, the same columns.

    ``paper_aori=False`` is ``--no-paper-aori`` (no depth image decoded), ``workers`` is
    ``--workers``. An unreadable log raises its error (exit code and message as the CLI's)
    unless ``strict=False``, which skips it with a warning, as the CLI does.
    """
    import pandas as pd

    from doraemon_replay.runtime.executor import each, make_executor
    from evaluators.logs import fill_setting_columns

    files = [str(p) for p in log_paths(paths)]
    if not files:
        raise UsageError("evaluate: name at least one log")
    rows: list[dict[str, Any] | None] = [None] * len(files)
    for i, res in each(make_executor(workers), _row, [(p, paper_aori) for p in files]):
        if isinstance(res, DoraemonError):
            if strict:
                raise res
            warnings.warn(f"skipped {files[i]}: {res}", stacklevel=2)
            continue
        rows[i] = res
    good = [(p, r) for p, r in zip(files, rows, strict=True) if r is not None]
    if not good:
        raise InputError(f"none of the {len(files)} logs could be read")
    table = pd.DataFrame([r for _, r in good])
    return fill_setting_columns(table, [p for p, _ in good])


def summarise(rows: pd.DataFrame, by: Sequence[str] = DEFAULT_BY) -> pd.DataFrame:
    """``doraemon eval``'s grouped summary: per group of ``by`` (any column, an overridden
    config key such as ``"retrieval.top_k"`` included) the episodes, SR, SPL, both AORIs,
    steps and the seeded bootstrap 95% intervals of SR and SPL."""
    from evaluators.table import summarise as summary

    return summary(rows, list(by))


def differences(rows: pd.DataFrame, by: Sequence[str] = DEFAULT_BY) -> list[dict[str, Any]] | None:
    """Each group's difference from the first one, every metric with its bootstrap 95%
    interval, as ``doraemon eval`` prints it (``None`` with fewer than two groups)."""
    from evaluators.table import differences as diffs

    return diffs(rows, list(by))


def subgoals(paths: PathsLike) -> pd.DataFrame:
    """``doraemon eval --subgoals``'s table: one row per subgoal of a GOAT log (one
    ``category`` row for an ObjectNav log)."""
    from evaluators.subgoals import subgoal_table

    return subgoal_table([str(p) for p in log_paths(paths)])


def replay_log(path: str | Path, *, tolerance: float = 0.0, keep_going: bool = False
               ) -> ReplayReport:
    """``doraemon replay`` of one log: today's agent against every logged decision.

    The report's ``ok`` says whether every step matched; ``first`` is the first
    :class:`~doraemon_replay.replay.strict.Divergence` (``first.describe()`` is the CLI's
    text), ``to_dict()`` the ``--report`` JSON. ``keep_going`` compares every step.
    """
    from doraemon_replay.replay import strict

    if tolerance < 0:
        raise UsageError("tolerance must be >= 0")
    return strict.replay_log(path, tolerance=tolerance, keep_going=keep_going)


def whatif(path: str | Path, overrides: Sequence[str], *, vlm: str | None = None) -> WhatIfReport:
    """``doraemon whatif LOG --set KEY=VALUE ...``: the agent re-run along the logged
    trajectory with ``overrides``; ``report.lines()`` is the CLI's text."""
    from doraemon_replay.replay.whatif import whatif_log

    return whatif_log(path, list(overrides), vlm=vlm)


def notebook_viewer_available() -> bool:
    """Whether Rerun's notebook widget (the ``rerun-notebook`` package) is installed."""
    return importlib.util.find_spec("rerun_notebook") is not None


def view(paths: PathsLike, *, save: str | Path | None = None, replay: bool = False,
         width: int | None = None, height: int | None = None) -> list[Path]:
    """``doraemon view``'s recording of each log, shown inline in a notebook or saved.

    With ``save`` the recording goes to that ``.rrd`` file (``doraemon view --save``; open it
    with ``rerun FILE.rrd``). Without it the viewer appears in the notebook's output through
    Rerun's notebook widget, which needs the ``rerun-notebook`` package of the installed
    rerun-sdk's version. ``replay=True`` marks the divergent steps (``--replay``).
    """
    from doraemon_replay.viz.rerun_view import build

    logs = log_paths(paths)
    for p in logs:
        if not p.exists():
            raise InputError(f"{p}: no such file")
    if save is None and not notebook_viewer_available():
        raise UsageError("inline viewing needs Rerun's notebook widget: pip install "
                         "'rerun-notebook==<your rerun-sdk version>'; or pass save='episode.rrd' "
                         "and open it with 'rerun episode.rrd'")
    marks: dict[str, dict[int, str]] = {}
    if replay:
        from doraemon_replay.replay.strict import divergence_marks, replay_log

        marks = {str(p): divergence_marks(replay_log(p, keep_going=True)) for p in logs}
    target = Path(save) if save is not None else None
    if target is not None:
        from doraemon_replay.files.outputs import check_output

        check_output(target, force=False, inputs=logs, flag="save")
    return build(logs, save=target, spawn=False, marks=marks, notebook=target is None,
                 size=(width, height))


__all__ = [
    "DEFAULT_BY", "PathsLike", "differences", "evaluate", "log_paths", "notebook_viewer_available",
    "open_log", "open_logs", "replay_log", "subgoals", "summarise", "view", "whatif",
]
