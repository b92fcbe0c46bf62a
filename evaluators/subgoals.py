"""The per-subgoal table (GOAT) and its summary per goal kind (the paper's Table 1(b) shape).

One row per subgoal of a GOAT log, from its ``/doraemon/subgoal`` records,
with success and SPL judged again from the log as GOAT defines them (an
instance goal only at a viewpoint of that instance, SPL from the subgoal's
start pose; :mod:`evaluators.success`) beside the recorder's verdict
(``success_logged``, ``spl_logged``, ``verdict_differs``), with the retrieval
statistics of the subgoal's own steps; an ObjectNav log gives one
``category`` row. ``retrieval_earlier_rate`` is the share of a subgoal's
retrievals whose best-ranked node was recorded during an earlier subgoal:
memory paying off later in the same house.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from doraemon_replay.config import metric_overrides
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import EpisodeRecord, SubgoalRecord
from evaluators.logs import eval_steps, log_config
from evaluators.measures import RetrievalStats, Success
from evaluators.success import differs

SUBGOAL_COLUMNS: tuple[str, ...] = (
    "log", "subgoal", "kind", "goal", "success", "spl", "steps", "path_length",
    "geodesic_distance", "retrieval_followed_rate", "retrieval_found_rate",
    "retrieval_earlier_rate", "outcome", "house_seed", "episode", "vlm_backend",
    "success_logged", "spl_logged", "verdict_differs",
)


@dataclass(frozen=True)
class _Outcome:
    """What a row takes from a subgoal record (GOAT) or the episode record (ObjectNav: one
    category subgoal; a log cut before its end has no outcome)."""

    index: int
    kind: str | None = None
    goal: str | None = None
    success: bool | None = None
    spl: float | None = None
    steps: int | None = None
    path_length: float | None = None
    geodesic_distance: float | None = None
    outcome: str | None = None

    @classmethod
    def of_subgoal(cls, s: SubgoalRecord) -> _Outcome:
        return cls(s.index, s.kind, s.goal, s.success, s.spl, s.steps, s.path_length,
                   s.geodesic_distance, s.outcome)

    @classmethod
    def of_episode(cls, ep: EpisodeRecord | None, category: str | None) -> _Outcome:
        goal = str(category or (ep.target if ep else None) or "")
        if ep is None:
            return cls(0, "category", goal)
        return cls(0, "category", goal, ep.success, ep.spl, ep.steps, ep.path_length,
                   ep.geodesic_distance, ep.stop_reason)


def subgoal_rows(path: str | Path, overrides: Sequence[str] = ()) -> list[dict[str, Any]]:
    """The per-subgoal rows of one log (``overrides``: metric settings, as ``eval --set``)."""
    path = Path(path)
    with EpisodeLog(path) as log:
        cfg = metric_overrides(log_config(log), overrides)
        seeds = log.seeds
        common = {"log": path.name, "house_seed": seeds.house_seed,
                  "episode": seeds.episode_index, "vlm_backend": log.vlm_backend}
        goat = log.is_goat
        if goat:
            subs = [_Outcome.of_subgoal(s) for s in log.subgoal_records()]
        else:
            task = log.task
            subs = [_Outcome.of_episode(log.episode_record(),
                                        task.category if task else None)]
        stats: dict[int, RetrievalStats] = {}
        node_subgoal: dict[str, int] = {}
        earlier: dict[int, list[bool]] = {}
        judged = Success(cfg)
        judged.reset(log.episode(), log.metadata)
        for step in eval_steps(log, {"segmentation"}):
            judged.update(step, {})
            k = int(step.record.subgoal or 0) if goat else 0
            for m in step.memory:
                if m.kind == "node" and m.node is not None:
                    node_subgoal[f"L3:{m.node.id}"] = k
            if k not in stats:
                stats[k] = RetrievalStats(cfg)
                stats[k].reset(None, log.metadata)
                # Nodes of earlier subgoals are known to every later subgoal's measure.
                for prev in stats.values():
                    stats[k].nodes.update(prev.nodes)
            stats[k].update(step, {})
            retrieval = step.record.retrieval
            ranked = (retrieval.ranked or []) if retrieval is not None else []
            if ranked and retrieval is not None and not retrieval.failed:
                earlier.setdefault(k, []).append(node_subgoal.get(ranked[0].id, k) < k)
        judged.result({})
    verdicts = {int(v["index"]): v for v in judged.detail.get("goals") or ()}
    rows = []
    for s in subs:
        k = s.index
        ret = stats[k].result({}) if k in stats else {"found_rate": None, "followed_rate": None}
        hits = earlier.get(k)
        logged = bool(s.success) if s.success is not None else None
        v = verdicts.get(k)  # eval's own verdict; None: the log lacks what it needs
        success, spl, geo = ((v["success"], v["spl"], v["geodesic_distance"]) if v is not None
                             else (logged, s.spl, s.geodesic_distance))
        rows.append({**common, "subgoal": k, "kind": s.kind, "goal": s.goal,
                     "success": success, "spl": spl, "steps": s.steps,
                     "path_length": s.path_length, "geodesic_distance": geo,
                     "success_logged": logged, "spl_logged": s.spl,
                     "verdict_differs": None if v is None or s.success is None
                     else differs(success, logged) or differs(spl, s.spl),
                     "retrieval_followed_rate": ret["followed_rate"],
                     "retrieval_found_rate": ret["found_rate"],
                     "retrieval_earlier_rate": float(np.mean(hits)) if hits else None,
                     "outcome": s.outcome})
    return rows


def subgoal_table(paths: Iterable[str | Path], overrides: Sequence[str] = ()) -> pd.DataFrame:
    rows = [r for p in paths for r in subgoal_rows(p, overrides)]
    return pd.DataFrame(rows, columns=list(SUBGOAL_COLUMNS))


def kind_summary(table: pd.DataFrame) -> pd.DataFrame:
    """SR and SPL (%) per goal kind and overall, as in the paper's Table 1(b)."""
    out = []
    for kind in ("category", "language", "image", "all"):
        part = table if kind == "all" else table[table["kind"] == kind]
        if part.empty:
            continue
        out.append({"kind": kind, "subgoals": len(part),
                    "SR (%)": 100.0 * part["success"].astype(float).mean(),
                    "SPL (%)": 100.0 * part["spl"].astype(float).fillna(0.0).mean(),
                    "steps": part["steps"].astype(float).mean(),
                    "retrieval followed (%)": 100.0 * part["retrieval_followed_rate"]
                    .astype(float).mean()})
    return pd.DataFrame(out)


def by_subgoal_index(table: pd.DataFrame) -> pd.DataFrame:
    """Per subgoal index: how much retrieval steers, and how often it draws on the memory of
    earlier subgoals (the trend says whether memory pays off later in an episode)."""
    g = table.groupby("subgoal")
    return pd.DataFrame({
        "subgoals": g.size(),
        "SR (%)": 100.0 * g["success"].apply(lambda s: s.astype(float).mean()),
        "retrieval followed (%)": 100.0 * g["retrieval_followed_rate"].apply(
            lambda s: s.astype(float).mean()),
        "top node from earlier subgoals (%)": 100.0 * g["retrieval_earlier_rate"].apply(
            lambda s: s.astype(float).mean()),
    }).reset_index()
