"""Evaluating logs: one streamed pass over a log feeds every measure.

Images are decoded only for the measures that need them (the paper AORI
reads depth, the first-visible step reads segmentation), so a summary-only
evaluation stays cheap.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from doraemon_replay.config import Config, get_value, metric_overrides
from doraemon_replay.log import schema as topics
from doraemon_replay.log.bundles import step_bundles
from doraemon_replay.log.codecs import image_pixels
from doraemon_replay.log.reader import EpisodeLog, decode_message, intrinsics_from
from doraemon_replay.log.records import MemoryRecord, StepRecord, VlmRecord
from doraemon_replay.numeric.quantize import mm_to_depth
from doraemon_replay.runtime.thread_limits import one_blas_thread
from evaluators.measures import DEFAULT_MEASURES, EvalStep, Measure, evaluate_episode

if TYPE_CHECKING:
    import pandas as pd


def _lazy(fn: Any) -> Any:
    cache: dict[str, Any] = {}

    def get() -> Any:
        if "v" not in cache:
            cache["v"] = fn()
        return cache["v"]

    return get


def eval_steps(log: EpisodeLog, needs: set[str]) -> Iterator[EvalStep]:
    """Evaluation steps in order; a 1.0 log's PNG depth (when needed) is decoded ahead on threads."""
    from doraemon_replay.runtime.executor import prefetch

    wanted = [topics.STEP, topics.VLM, topics.MEMORY]
    if "depth" in needs:
        wanted += [topics.DEPTH, topics.CALIBRATION]
    if "segmentation" in needs:
        wanted.append(topics.SEGMENTATION)

    def bundles() -> Iterator[tuple[StepRecord, list[VlmRecord], list[MemoryRecord],
                                    dict[str, Any]]]:
        # Segmentation is decoded only if a measure asks for it (a step that lists its
        # visible objects needs no image): its message stays bytes until then.
        for b in step_bundles(log, wanted, undecoded=(topics.SEGMENTATION, topics.CALIBRATION)):
            yield b.step, b.vlm, b.memory, b.messages

    # A camera's calibration message is the same bytes step after step: it is parsed once
    # and its matrix reused while the bytes repeat.
    last_cal: list[Any] = [None, None]  # [bytes, K]

    def intrinsics(m: Any) -> np.ndarray:
        if m.data != last_cal[0]:
            k = intrinsics_from(decode_message(log.path, m.schema, m.data)).matrix()
            k.setflags(write=False)  # shared by the steps
            last_cal[:] = [m.data, k]
        shared: np.ndarray = last_cal[1]
        return shared

    def build(bundle: tuple[StepRecord, list[VlmRecord], list[MemoryRecord], dict[str, Any]]
              ) -> EvalStep:
        record, vlm, memory, images = bundle
        depth_msg, seg_msg = (images[t].data if t in images else None
                              for t in (topics.DEPTH, topics.SEGMENTATION))
        seg_schema = images[topics.SEGMENTATION].schema if seg_msg is not None else ""
        mm = image_pixels(depth_msg) if depth_msg is not None else None
        cal = images.get(topics.CALIBRATION)
        return EvalStep(record, vlm, memory,
                        _lazy(lambda: mm_to_depth(mm) if mm is not None else None),
                        _lazy(lambda: image_pixels(decode_message(log.path, seg_schema, seg_msg))
                              .astype(np.int32) if seg_msg is not None else None),
                        intrinsics(cal) if cal is not None else None,
                        lambda: mm)

    # A 1.0 log's depth is PNG: decoding it ahead on threads overlaps the measures. A 1.1
    # log's depth is a raw image, a copy-free view: threads would only add hand-offs.
    if "depth" in needs and _png_depth(log):
        yield from prefetch(build, bundles())
    else:
        yield from map(build, bundles())


def _png_depth(log: EpisodeLog) -> bool:
    return any(ch.topic == topics.DEPTH and log.summary.schemas[ch.schema_id].name
               == "foxglove.CompressedImage" for ch in log.summary.channels.values()
               if ch.schema_id in log.summary.schemas)


def log_config(log: EpisodeLog) -> Config:
    return log.config


def metadata_columns(log: EpisodeLog) -> dict[str, Any]:
    meta, seeds, task = log.meta, log.seeds, log.task
    return {
        "log": log.path.name, "source": log.source,
        "house_seed": seeds.house_seed, "episode": seeds.episode_index,
        "target": task.category if task else None, "vlm_backend": meta.vlm_backend,
        "vlm_model": meta.vlm_model, "embedder": meta.embedder,
        "config_hash": meta.config_hash, "preset": meta.preset,
        "recovered": log.recovered,
        **{f"ablation_{k}": v for k, v in (meta.ablation or {}).items()},
    }


def evaluate_log(path: str | Path, config: Config | None = None, *,
                 measures: Iterable[type[Measure]] = DEFAULT_MEASURES) -> dict[str, Any]:
    """Every measure of one log (with the log's own config unless one is given)."""
    measures = list(measures)
    needs = set().union(*(m.needs for m in measures)) if measures else set()
    with EpisodeLog(path) as log, one_blas_thread():
        cfg = config or log_config(log)
        episode = log.episode()
        return evaluate_episode(eval_steps(log, needs), episode, cfg, measures,
                                context=log.metadata)


def episode_row(path: str | Path, *, paper_aori: bool = True) -> dict[str, Any]:
    """The flat table row of one log: stable metric names plus metadata columns."""
    return evaluate_row(path, paper_aori=paper_aori)[0]


@dataclass(frozen=True)
class PlotInputs:
    """What one log's figures take from its metadata: the house spec (its JSON, as
    :func:`evaluators.plots.trajectory` draws it), the targets, the stuck threshold."""

    house: dict[str, Any] | None
    goal_ids: list[int]
    stuck_threshold: float


def evaluate_row(path: str | Path, *, paper_aori: bool = True,
                 overrides: Sequence[str] = ()) -> tuple[dict[str, Any], dict[str, Any],
                                                         PlotInputs]:
    """(table row, full measure results, the metadata plots need) of one log.

    ``overrides``: metric ``KEY=VALUE`` settings (``eval --set``) over the log's own config;
    each is a column named by its key, as ``record --grid`` names them."""
    measures = DEFAULT_MEASURES if paper_aori else tuple(
        m for m in DEFAULT_MEASURES if m.name != "aori_paper")
    with EpisodeLog(path) as log, one_blas_thread():
        cfg = metric_overrides(log_config(log), overrides) if overrides else log_config(log)
        needs = set().union(*(m.needs for m in measures))
        episode = log.episode()
        res = evaluate_episode(eval_steps(log, needs), episode, cfg, measures,
                               context=log.metadata)
        row = metadata_columns(log)
        plot_meta = PlotInputs(log.meta.house, log.goal_ids, cfg.stuck.score_threshold)
    ended = episode
    stuck, vlm, ret = res["stuck"], res["vlm"], res["retrieval"]
    judged = res.get("success_detail") or {}
    row.update({
        "success": res["success"], "spl": res["spl"], "path_length": res["path_length"],
        "geodesic_distance": judged["geodesic_distance"] if judged.get("recomputed")
        else ended.geodesic_distance if ended else None, "steps": res["steps"],
        # the recorder's verdict as logged, and whether eval's (recomputed) differs from it
        "success_logged": ended.success if ended else None,
        "spl_logged": ended.spl if ended else None, "verdict_differs": judged.get("differs"),
        "discrete_steps": res["discrete_steps"], "aori_paper": res.get("aori_paper"),
        "aori_position": res["aori_position"], "net_displacement": res["net_displacement"],
        "stop_reason": ended.stop_reason if ended else None,
        "first_target_visible_step": res.get("first_target_visible_step"),
        "stuck_steps": sum(stuck["flags"]), "stuck_spells": len(stuck["spells"]),
        "vlm_calls": vlm["total"], "vlm_cache_hits": vlm["cache_hits"],
        "vlm_tokens_in": vlm["tokens_in"], "vlm_tokens_out": vlm["tokens_out"],
        "vlm_cost_estimate": vlm["cost_estimate"], "vlm_latency_ms_mean": vlm["latency_ms_mean"],
        "retrieval_found_rate": ret["found_rate"], "retrieval_followed_rate": ret["followed_rate"],
        "delta_theta_deg": cfg.steps.delta_theta_deg,
        **{f"vlm_injected_{kind}": vlm["injected"].get(kind, 0) for kind in INJECTED_KINDS},
        **overridden_keys(cfg),
        **{key: get_value(cfg, key) for key in _set_keys(overrides)},
    })
    if episode is not None and episode.task_kind == "goat":
        # A GOAT episode: SR and SPL averaged over its subgoals (per-subgoal rows: eval
        # --subgoals); AORI over the whole episode.
        recomputed = bool(judged.get("recomputed"))
        row.update({"task_kind": "goat",
                    "success": judged["success_rate"] if recomputed
                    else episode.subgoal_success_rate,
                    "spl": judged["spl"] if recomputed else episode.spl,
                    "success_logged": episode.subgoal_success_rate,
                    "subgoals": episode.subgoals})
    return row, res, plot_meta


def _set_keys(overrides: Sequence[str]) -> list[str]:
    return [item.partition("=")[0].strip() for item in overrides]


# The stand-in's error kinds (doraemon_replay.vlm.standin); every row has each column.
INJECTED_KINDS = ("missed_detection", "confusion", "false_stop", "wrong_arrow", "malformed")


def overridden_keys(cfg: Config) -> dict[str, Any]:
    """The config keys whose value differs from the config's own preset, by dotted name
    (``ablation.dorsal_stream``), so ``eval --by`` can group by any setting a grid varied.
    The backend is its own column (vlm_backend) and stays out."""
    from doraemon_replay.config import PRESETS, get_value

    if cfg.preset not in PRESETS:
        return {}
    base = _preset(cfg.preset)
    if cfg == base:  # the common case: nothing overridden, one comparison
        return {}
    return {k: get_value(cfg, k) for k in _keys()
            if k != "vlm.backend" and get_value(cfg, k) != get_value(base, k)}


@functools.lru_cache(maxsize=8)
def _preset(name: str) -> Config:
    """A preset's config, built once (configs are frozen)."""
    from doraemon_replay.config import preset

    return preset(name)


@functools.lru_cache(maxsize=1)
def _keys() -> tuple[str, ...]:
    from doraemon_replay.config import all_keys

    return tuple(all_keys())


def fill_setting_columns(rows: pd.DataFrame, paths: list[str]) -> pd.DataFrame:
    """A config key one log overrides is a column of every row: the other logs get their own
    value of it (their preset's), so ``--by KEY`` groups them all. ``rows[i]`` is
    ``paths[i]``'s row (``doraemon eval`` and :func:`doraemon_replay.api.evaluate`)."""
    from doraemon_replay.config import all_keys, get_value

    for column in ("success", "success_logged"):
        if column in rows.columns and rows[column].map(lambda v: isinstance(v, float)).any():
            # A GOAT row's success is its share of subgoals: beside ObjectNav rows the column
            # is a float one (True as 1.0, None as NaN), one type as Parquet needs.
            rows[column] = rows[column].astype(float)
    keys = [c for c in rows.columns if "." in c and c in set(all_keys(Config()))]
    missing = [k for k in keys if rows[k].isna().any()]
    if not missing:
        return rows
    for i, path in enumerate(paths):
        if not rows.loc[i, missing].isna().any():
            continue
        with EpisodeLog(path) as log:
            cfg = log.config
        for k in missing:
            if rows.at[i, k] is None or rows.at[i, k] != rows.at[i, k]:
                rows.at[i, k] = get_value(cfg, k)
    return rows
