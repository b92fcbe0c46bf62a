"""What-if re-evaluation: the logged trajectory (open loop) under changed parameters.

The parts that need no new VLM answer run again: memory, hierarchy,
retrieval, stuck detection, escape choice, the precision trigger, and AORI
(the evaluators' measures, under the log's config with the overrides).
Where a changed decision would need an answer the cache lacks, the step is
counted and reported, and the logged answer of the same step and role stands
in for it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import msgspec

from doraemon_replay.config import Config
from doraemon_replay.errors import UsageError
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import DecisionRecord
from doraemon_replay.replay.session import (
    prehashed_frames,
    rebuild,
    replay_agent,
)
from doraemon_replay.replay.subgoals import SubgoalDriver
from doraemon_replay.runtime.thread_limits import one_blas_thread
from evaluators.measures import (
    AoriPaperMeasure,
    AoriPositionMeasure,
    EvalStep,
    Steps,
    StuckAnalysis,
    evaluate_episode,
)


def _top1(decision: DecisionRecord | None) -> str | None:
    r = decision.retrieval if decision is not None else None
    return r.ranked[0].id if r is not None and r.ranked else None


def _flag(decision: DecisionRecord | None) -> bool:
    s = decision.stuck if decision is not None else None
    return bool(s is not None and s.flag)


def spans(steps: list[int]) -> str:
    """``[18, 19, 20, 21, 30]`` -> ``"18-21, 30"``."""
    if not steps:
        return "none"
    out, start, prev = [], steps[0], steps[0]
    for s in [*steps[1:], None]:
        if s is not None and s == prev + 1:
            prev = s
            continue
        out.append(f"{start}-{prev}" if prev != start else f"{start}")
        if s is not None:
            start = prev = s
    return ", ".join(out)


@dataclass
class WhatIfReport:
    path: Path
    overrides: list[str]
    steps: int = 0
    top1_changed: list[int] = field(default_factory=list)
    stuck_logged: list[int] = field(default_factory=list)
    stuck_whatif: list[int] = field(default_factory=list)
    escapes_logged: list[int] = field(default_factory=list)
    escapes_whatif: list[int] = field(default_factory=list)
    precision_logged: int | None = None
    precision_whatif: int | None = None
    chosen_changed: list[int] = field(default_factory=list)
    needs_vlm: list[dict[str, Any]] = field(default_factory=list)
    aori: dict[str, float | None] = field(default_factory=dict)
    decisions: list[dict[str, Any]] = field(default_factory=list)  # the what-if decisions
    answered_by: str = "log"  # who answered the changed requests: the log or the stand-in

    def lines(self) -> list[str]:
        n = self.steps
        vlm_steps = sorted({int(m["step"]) for m in self.needs_vlm if m["step"] is not None})
        return [
            f"{self.path.name} with {' '.join(self.overrides) or '(no overrides)'}:",
            f"  retrieval top-1 changed on {len(self.top1_changed)} of {n} steps"
            + (f" ({spans(self.top1_changed)})" if self.top1_changed else ""),
            f"  stuck flagged on steps {spans(self.stuck_whatif)} instead of "
            f"{spans(self.stuck_logged)}",
            f"  escapes at steps {spans(self.escapes_whatif)} instead of "
            f"{spans(self.escapes_logged)}",
            f"  precision mode from step {self.precision_whatif} instead of {self.precision_logged}",
            f"  chosen arrow changed on {len(self.chosen_changed)} steps"
            + (" (with the logged answers)" if self.answered_by == "log"
               else f" (changed requests answered by {self.answered_by})")
            + (f" ({spans(self.chosen_changed)})" if self.chosen_changed else ""),
            f"  needs a new VLM answer at {len(vlm_steps)} steps: {spans(vlm_steps)}"
            + ((" (the logged answer stood in)" if self.answered_by == "log"
                else f" ({self.answered_by} answered)") if vlm_steps else ""),
            "  AORI " + ", ".join(f"{k} {v:.3f}" for k, v in self.aori.items() if v is not None),
        ]

    def row(self) -> dict[str, Any]:
        return {"log": self.path.name, "overrides": " ".join(self.overrides), "steps": self.steps,
                "retrieval_top1_changed": len(self.top1_changed),
                "stuck_steps": len(self.stuck_whatif), "stuck_steps_logged": len(self.stuck_logged),
                "first_stuck_step": self.stuck_whatif[0] if self.stuck_whatif else None,
                "escapes": len(self.escapes_whatif), "precision_step": self.precision_whatif,
                "chosen_changed": len(self.chosen_changed),
                "vlm_answers_needed": len(self.needs_vlm), "answered_by": self.answered_by,
                **{f"{k}": v for k, v in self.aori.items()}}


def _pose_only(log: EpisodeLog, report: WhatIfReport, overrides: list[str]) -> WhatIfReport:
    """A log without agent decisions (a robot's run): stuck detection and AORI on its poses,
    by the evaluators' measures under the log's own config with the overrides."""
    from doraemon_replay.config import apply_overrides

    cfg = apply_overrides(log.config, overrides)
    res = evaluate_episode(log.steps(), None, cfg, (Steps, AoriPositionMeasure, StuckAnalysis),
                           context=log.metadata)
    report.steps = int(res["steps"])
    report.stuck_whatif = [i for i, f in enumerate(res["stuck"]["flags"]) if f]
    report.aori = {"aori_paper": None, "aori_position": res["aori_position"]}
    return report


def whatif_log(path: str | Path, overrides: Iterable[str], *, vlm: str | None = None
               ) -> WhatIfReport:
    """Re-evaluate one log along its trajectory. ``vlm="standin"`` answers the requests that
    changed with the stand-in (from each frame's perception) instead of the logged answer of
    the same step and role, so the decisions that would change show."""
    path = Path(path)
    overrides = list(overrides)
    report = WhatIfReport(path, overrides)
    with EpisodeLog(path) as log, one_blas_thread():
        if log.source != "sim" and not any(True for _ in log.messages(["/doraemon/vlm"])):
            return _pose_only(log, report, overrides)
        rb = rebuild(log, overrides)
        answerer = None
        if vlm is not None:
            from doraemon_replay.vlm.backends import OLD_NAMES
            from doraemon_replay.vlm.standin import StandinVlm

            if OLD_NAMES.get(vlm, vlm) != "standin":
                raise UsageError(f"what-ifs answer changed requests with --vlm standin only "
                                 f"(got {vlm!r}); a live model belongs in 'doraemon resim'")
            answerer = StandinVlm(rb.config.vlm)
        report.answered_by = answerer.name if answerer else "log"
        agent, backend = replay_agent(rb, answerer)
        subgoals = SubgoalDriver.of(log, rb.task, rb.seed)  # GOAT: one task per subgoal
        subgoals.reset(agent)
        cfg: Config = rb.config

        def compared() -> Iterator[EvalStep]:
            """Each step stepped and compared, then handed to the measures (the AORIs)."""
            for step, obs in prehashed_frames(log.bundles(segmentation=answerer is not None)):
                report.steps += 1
                logged = step.decision
                made = agent.step(obs, subgoals.task_for(agent, step)).as_logged()
                report.decisions.append(made)
                new = msgspec.convert(made, DecisionRecord)  # typed, as the logged one
                k = obs.step
                if _top1(logged) != _top1(new):
                    report.top1_changed.append(k)
                if _flag(logged):
                    report.stuck_logged.append(k)
                if _flag(new):
                    report.stuck_whatif.append(k)
                if logged is not None and logged.escape:
                    report.escapes_logged.append(k)
                if new.escape:
                    report.escapes_whatif.append(k)
                if report.precision_logged is None and logged is not None and \
                        logged.precision is not None and logged.precision.active:
                    report.precision_logged = k
                if report.precision_whatif is None and new.precision is not None and \
                        new.precision.active:
                    report.precision_whatif = k
                if (logged.chosen if logged is not None else None) != new.chosen:
                    report.chosen_changed.append(k)
                yield EvalStep(step, _depth=partial(getattr, obs, "depth"),
                               intrinsics=obs.intrinsics.matrix())

        res = evaluate_episode(compared(), None, cfg, (AoriPaperMeasure, AoriPositionMeasure),
                               context=log.metadata)
        report.needs_vlm = backend.misses
        report.aori = {"aori_paper": res["aori_paper"], "aori_position": res["aori_position"]}
    return report
