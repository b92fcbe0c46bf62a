"""Strict replay: the logged observations through today's agent, every decision compared.

The first divergent step is reported with the field, the logged and the
replayed value, and the inputs that differ (a changed prompt is shown as the
section and line that changed). A cache miss caused by a divergence is
reported as that divergence.
"""

from __future__ import annotations

import gc
import json
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from doraemon_replay.agent.core import Agent
from doraemon_replay.errors import InputError
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import StepRecord
from doraemon_replay.replay.ci_output import classname_of
from doraemon_replay.replay.compare import first_difference, prompt_difference
from doraemon_replay.replay.session import (
    Rebuilt,
    StreamedReplay,
    WhatIfVlm,
    prehashed_frames,
    rebuild,
    replay_agent,
)
from doraemon_replay.replay.subgoals import SubgoalDriver
from doraemon_replay.runtime.thread_limits import one_blas_thread
from doraemon_replay.types import Observation


@dataclass
class Divergence:
    step: int
    field: str
    logged: Any
    replayed: Any
    detail: str = ""

    def describe(self) -> str:
        text = (f"step {self.step}: {self.field} differs: logged {_short(self.logged)}, "
                f"replayed {_short(self.replayed)}")
        return text + (f"\n  {self.detail}" if self.detail else "")

    def to_dict(self) -> dict[str, Any]:
        return {"step": self.step, "field": self.field, "logged": self.logged,
                "replayed": self.replayed, "detail": self.detail}


def _short(value: Any, n: int = 120) -> str:
    text = repr(value)
    return text if len(text) <= n else text[: n - 3] + "..."


@dataclass
class ReplayReport:
    path: Path
    steps: int = 0
    matched: int = 0
    first: Divergence | None = None
    per_step: list[dict[str, Any]] = field(default_factory=list)
    tolerance: float = 0.0
    classname: str = ""  # the CI reports' test class (ci_output.classname_of), not in to_dict

    @property
    def ok(self) -> bool:
        return self.first is None

    def to_dict(self) -> dict[str, Any]:
        return {"log": str(self.path), "steps": self.steps, "matched": self.matched,
                "ok": self.ok, "tolerance": self.tolerance,
                "first_divergence": self.first.to_dict() if self.first else None,
                "steps_detail": self.per_step}


def divergence_marks(report: ReplayReport) -> dict[int, str]:
    """The divergent steps of a ``keep_going`` report, as the viewer marks them."""
    return {s["step"]: "diverged: " + s["divergence"]["field"] for s in report.per_step
            if not s["ok"]}


def _vlm_detail(misses: list[dict[str, Any]]) -> str:
    if not misses:
        return ""
    m = misses[0]
    if m["logged_prompt"] is None:
        return (f"the log has no cached answer for step {m['step']}, role {m['role']}, key "
                f"{m['key']} (a damaged or edited log, or a question the logged run never asked)")
    return f"and so the {m['role']} request changed: " + prompt_difference(
        str(m["logged_prompt"]), str(m["prompt"]))


@contextmanager
def _older_objects_frozen() -> Iterator[None]:
    """The cyclic garbage collector's passes during one log skip every object made before
    it (the modules, numpy's, scipy's and OpenCV's, earlier logs' reports): going over them
    again and again was 5-7 % of a replay's CPU time, and none of them is this log's garbage.
    They go back to the oldest generation afterwards (what of them became garbage meanwhile
    is collected then); nothing in a replay's decisions depends on when a collection runs."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def replay_log(path: str | Path, *, overrides: Iterable[str] = (), tolerance: float = 0.0,
               keep_going: bool = False) -> ReplayReport:
    """Strictly replay one log. ``keep_going`` compares every step even after a divergence."""
    path = Path(path)
    with _older_objects_frozen(), EpisodeLog(path) as log, one_blas_thread():
        if log.source != "sim" and not any(True for _ in log.messages(["/doraemon/vlm"])):
            raise InputError(f"{path}: a {log.source} log without agent decisions; use "
                             "'doraemon agent-pass' or 'doraemon whatif' instead")
        # One pass over the file; a log whose records come in another order than the
        # recorder writes them is replayed again the two-pass way (the same report).
        stream = StreamedReplay(log, overrides)
        agent, standin = stream.agent()
        report = _replay(log, path, stream.rb, agent, standin, stream.frames(), stream.tree,
                         tolerance=tolerance, keep_going=keep_going)
        if not stream.consistent():
            rb = rebuild(log, overrides)
            agent, standin = replay_agent(rb)
            report = _replay(log, path, rb, agent, standin,
                             prehashed_frames(log.bundles(segmentation=False)),
                             lambda step, _tree: rb.rebuilds.get(step),
                             tolerance=tolerance, keep_going=keep_going)
        report.classname = classname_of(log.metadata)  # the CLI's reports need no reopening
        return report


def _replay(log: EpisodeLog, path: Path, rb: Rebuilt, agent: Agent, standin: WhatIfVlm,
            frames: Iterable[tuple[StepRecord, Observation]],
            logged_tree_of: Callable[[Any, Any], Any], *, tolerance: float,
            keep_going: bool) -> ReplayReport:
    report = ReplayReport(path, tolerance=tolerance)
    subgoals = SubgoalDriver.of(log, rb.task, rb.seed)  # GOAT: one task per subgoal
    subgoals.reset(agent)
    # Hierarchy rebuilds live on /doraemon/memory, not in the step record: compared too.
    for step, obs in frames:  # replay needs no ground truth
        report.steps += 1
        if step.decision is None:
            raise InputError(f"{path}: step {step.step} has no decision to compare")
        logged = step.decision.to_json()
        seen = len(standin.misses)
        embed_seen = len(rb.embedder.misses) if rb.embedder else 0
        decision = agent.step(obs, subgoals.task_for(agent, step))
        replayed = decision.as_logged()
        misses = standin.misses[seen:]
        # Equal JSON values have no first difference: skip the walk for matching steps.
        diff = None if logged == replayed else first_difference(logged, replayed,
                                                                tolerance=tolerance)
        if diff is None:
            tree = decision.rebuild or None
            logged_tree = logged_tree_of(obs.step, tree)
            # Equal as Python values is equal as JSON values (a JSON-able tree's numbers and
            # strings compare alike in both), so only a tree that differs is put through
            # JSON, where its tuples become lists as in the logged one, and compared again.
            if logged_tree != tree:
                tree = json.loads(json.dumps(tree)) if tree is not None else None
                if logged_tree != tree:
                    diff = first_difference({"rebuild": logged_tree}, {"rebuild": tree},
                                            tolerance=tolerance)
        if diff is None and not misses:
            report.matched += 1
            report.per_step.append({"step": obs.step, "ok": True})
            continue
        unanswered = [m for m in misses if m["logged_prompt"] is None]
        if unanswered:  # nothing logged for this request: a missing cache entry
            m = unanswered[0]
            diff_field, a, b = f"vlm[{m['role']}] cache entry", "<none logged>", m["key"][:16]
        elif diff is None:  # only possible with a tolerance: the prompts still differ
            m = misses[0]
            diff_field, a, b = f"vlm[{m['role']}] request", "logged prompt", "changed prompt"
        else:
            diff_field, a, b = diff.path, diff.logged, diff.replayed
        detail = _vlm_detail(misses)
        if rb.embedder and len(rb.embedder.misses) > embed_seen:
            detail += ("\n  " if detail else "") + (
                f"the embedded text changed: {rb.embedder.misses[embed_seen][:60]!r} "
                "was never embedded in the log")
        div = Divergence(obs.step, diff_field, a, b, detail)
        report.per_step.append({"step": obs.step, "ok": False, "divergence": div.to_dict()})
        if report.first is None:
            report.first = div
        if not keep_going:
            break
    return report
