"""Evaluator figures over logs recorded by ``doraemon record`` at 640x360: ``doraemon eval``
with and without the paper AORI against a plain read + decode of the depth images alone
(marginal cost per step, so start-up cancels)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.common import doraemon
from bench.workload import DEPTH, Workload, plain_read


def _eval(paths: Sequence[Path], *flags: str) -> float:
    return doraemon("eval", *map(str, paths), *flags)


def run(work: Workload, rounds: int = 3) -> dict[str, tuple[float, str]]:
    one, many = work.logs, work.many
    extra = work.steps_many - work.steps
    depth, paper, light, whole = [], [], [], []
    for _ in range(rounds):  # interleaved, so a change in the machine's load hits all three
        depth.append(plain_read(many, [DEPTH]) / work.steps_many * 1000)
        t1, t2 = _eval(one), _eval(many)
        paper.append((t2 - t1) / extra * 1000)
        whole.append(t2)
        t1, t2 = _eval(one, "--no-paper-aori"), _eval(many, "--no-paper-aori")
        light.append((t2 - t1) / extra * 1000)
    figs = {"read_decode_depth_ms_per_step_640x360": (min(depth), "ms"),
            "eval_paper_aori_ms_per_step": (min(paper), "ms"),
            "eval_no_paper_aori_ms_per_step": (min(light), "ms"),
            "eval_paper_aori_vs_depth_read_ratio": (min(paper) / min(depth), "x"),
            "eval_logs": (float(len(many)), "logs"),
            "eval_logs_steps": (float(work.steps_many), "steps"),
            "eval_logs_s": (min(whole), "s")}
    assert all(math.isfinite(v) for v, _ in figs.values())
    return figs
