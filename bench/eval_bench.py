"""Evaluator figures over logs recorded by ``doraemon record`` at 640x360: ``doraemon eval``
with and without the paper AORI against a plain read + decode of the depth images alone
(marginal cost per step, so start-up cancels)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.common import doraemon, marginal_ms
from bench.workload import DEPTH, Workload, plain_read_fresh


def _eval(paths: Sequence[Path], *flags: str) -> tuple[float, float]:
    return doraemon("eval", *map(str, paths), *flags)


def run(work: Workload, rounds: int = 9) -> dict[str, tuple[float, str]]:
    one, many = work.logs, work.many
    extra = work.steps_many - work.steps
    per: dict[str, list[float]] = {k: [] for k in ("depth", "depth_cpu", "whole")}
    for _ in range(rounds):  # interleaved, so a change in the machine's load hits all three
        wall, cpu = plain_read_fresh(many, [DEPTH])
        per["depth"].append(wall / work.steps_many * 1000)
        per["depth_cpu"].append(cpu / work.steps_many * 1000)
        for key, flags in (("paper", ()), ("light", ("--no-paper-aori",))):
            (w1, c1), (w2, c2) = _eval(one, *flags), _eval(many, *flags)
            for part, value in (("w1", w1), ("c1", c1), ("w2", w2), ("c2", c2)):
                per.setdefault(f"{key}_{part}", []).append(value)
            if key == "paper":
                per["whole"].append(w2)
    best = {k: min(per[k]) for k in ("depth", "depth_cpu", "whole")}
    for key in ("paper", "light"):
        best[key] = marginal_ms(per[f"{key}_w1"], per[f"{key}_w2"], extra)
        best[f"{key}_cpu"] = marginal_ms(per[f"{key}_c1"], per[f"{key}_c2"], extra)
    figs = {"read_decode_depth_ms_per_step_640x360": (best["depth"], "ms"),
            "eval_paper_aori_ms_per_step": (best["paper"], "ms"),
            "eval_no_paper_aori_ms_per_step": (best["light"], "ms"),
            "eval_paper_aori_vs_depth_read_ratio": (best["paper"] / best["depth"], "x"),
            "read_decode_depth_cpu_ms_per_step_640x360": (best["depth_cpu"], "ms"),
            "eval_paper_aori_cpu_ms_per_step": (best["paper_cpu"], "ms"),
            "eval_paper_aori_vs_depth_read_cpu_ratio": (best["paper_cpu"] / best["depth_cpu"],
                                                        "x"),
            "eval_logs": (float(len(many)), "logs"),
            "eval_logs_steps": (float(work.steps_many), "steps"),
            "eval_logs_s": (best["whole"], "s")}
    assert all(math.isfinite(v) for v, _ in figs.values())
    return figs
