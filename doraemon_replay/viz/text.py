"""The text stage: the VLM exchanges, the knowledge graph, the agent's events, replay marks.

``vlm/<role>`` rows read at a glance: the parsed result first (the arrow
chosen, the stop vote, the caption, the knowledge graph's target and rooms),
then the answer's reasoning, then source and latency. ``vlm/exchange`` is a
markdown document with every prompt and answer of the step in full.
``agent/knowledge_graph``, ``agent/events`` (escapes, fallbacks, flags,
precision mode, stop), ``agent/source``; ``replay/divergence`` and
``whatif/*`` when asked for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from doraemon_replay.log.records import DecisionRecord, Metadata, StepRecord, VlmRecord
from doraemon_replay.viz.bundles import StepBundle
from doraemon_replay.vlm.parsing import parse_action, parse_done, parse_json_object

REASONING_CHARS = 220


def reasoning(answer: str) -> str:
    """The answer's prose before its JSON, on one line."""
    text = answer.split("{", 1)[0] if "{" in answer else answer
    text = " ".join(text.split())
    if not text:
        text = " ".join(answer.split())
    return text if len(text) <= REASONING_CHARS else text[:REASONING_CHARS - 1] + "\u2026"


def parsed_result(role: str, answer: str, candidates: list[int]) -> str:
    """What the agent took from an answer, in a few words."""
    if role == "exec":
        got = parse_action(answer, candidates or list(range(100)))
        return f"arrow {got.value}" if got.value is not None else f"unusable: {got.reason}"
    if role == "stop":
        got = parse_done(answer)
        return f"stop vote {got.value}" if got.value is not None else f"unusable: {got.reason}"
    if role == "decompose":
        obj, _ = parse_json_object(answer)
        if not obj:
            return "graph: unparsed (category-only fallback)"
        rooms = obj.get("rooms") or []
        return (f"graph: {obj.get('target')}, rooms "
                f"{', '.join(map(str, rooms)) if isinstance(rooms, list) else rooms}")
    if role == "caption":
        return "caption"
    return role


def _latency(v: VlmRecord) -> str:
    return f", {float(v.latency_ms):.0f} ms" if v.latency_ms is not None else ""


class TextStage:
    def __init__(self, rr: Any, rec: Any, prefix: str, path: Path, meta: Metadata,
                 source: str, subgoals: int | None = None) -> None:
        """``subgoals``: a GOAT log's subgoal count (None for any other log)."""
        self.rr, self.rec, self.p = rr, rec, prefix
        task = meta.task_of()
        what = (task.category if task else None) if subgoals is None else \
            f"goat, {subgoals} subgoals (goal/text)"
        rec.log(f"{prefix}agent/source", rr.TextDocument(
            f"log {path.name}\nsource {source}\ntask {what}\n"
            f"vlm {meta.vlm_backend} {meta.vlm_model or ''}\nembedder {meta.embedder}\n"
            f"preset {meta.preset}\nconfig {meta.config_hash}"), static=True)

    def step(self, b: StepBundle, marks: dict[int, str] | None,
             whatif: dict[str, Any] | None) -> None:
        rr, rec, p, s = self.rr, self.rec, self.p, b.record
        cands = [int(c.id) for c in s.candidates or []]
        docs = []
        for v in b.vlm:
            role, answer = str(v.role), str(v.answer or "")
            head = parsed_result(role, answer, cands)
            rec.log(f"{p}vlm/{role}", rr.TextLog(
                f"{head} | {reasoning(answer)} [{v.source}{_latency(v)}]",
                level="INFO" if not head.startswith("unusable") else "WARN"))
            docs.append(f"## {role}: {head}\n\n{v.source}{_latency(v)}, model "
                        f"{v.model}, key `{str(v.key)[:16]}`\n\n### Answer\n\n"
                        f"```text\n{answer}\n```\n\n### Prompt\n\n```text\n{v.prompt}\n```")
        if docs:
            rec.log(f"{p}vlm/exchange", rr.TextDocument(
                f"# Step {b.step}: {len(docs)} VLM exchange{'s' if len(docs) > 1 else ''}\n\n"
                + "\n\n".join(docs), media_type=rr.MediaType.MARKDOWN))
        decision = s.decision
        if decision is not None and decision.graph:
            rec.log(f"{p}agent/knowledge_graph", rr.TextDocument(
                "\n".join(f"{key}: {val}" for key, val in decision.graph.items())))
        for level, event in events(s):
            rec.log(f"{p}agent/events", rr.TextLog(event, level=level))
        if marks and b.step in marks:
            rec.log("replay/divergence", rr.TextLog(f"step {b.step}: {marks[b.step]}",
                                                    level="WARN"))
        if whatif is not None:
            ws = (whatif.get("stuck") or {}).get("score")
            rec.log("whatif/stuck_score", rr.Scalars(float("nan") if ws is None else ws))
            if whatif.get("escape"):
                rec.log("whatif/events", rr.TextLog(f"step {b.step}: what-if escape "
                                                    f"{whatif['escape']}", level="WARN"))

    def finish(self) -> None:
        """Nothing is kept across steps."""


def events(step: StepRecord) -> list[tuple[str, str]]:
    """The events of a step worth a line in the viewer's event log."""
    out = []
    k = step.step
    decision = step.decision or DecisionRecord()
    if decision.escape:
        e = decision.escape
        out.append(("WARN", f"step {k}: stuck -> escape {e.kind} {e.action}"))
    if decision.fallback:
        f = decision.fallback
        out.append(("WARN", f"step {k}: VLM answer unusable ({f.reason}), fallback to "
                    f"arrow {f.chosen}"))
    for flag in decision.flags or []:
        out.append(("DEBUG", f"step {k}: {flag}"))
    precision = decision.precision
    if precision is not None and precision.trigger and precision.step == k:
        out.append(("INFO", f"step {k}: precision mode on ({precision.trigger})"))
    if step.action is not None and step.action.type == "stop":
        out.append(("INFO", f"step {k}: stop ({decision.stop_reason})"))
    return out
