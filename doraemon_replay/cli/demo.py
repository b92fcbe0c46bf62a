"""Run the whole pipeline on the embedded default: no network, no API key.

Example:

    doraemon demo
    doraemon demo --out demo-output --house-seed 3 --episodes 3 --goat-subgoals 3

It generates a house, records episodes with the offline stand-in VLM (it
answers from each request alone: the prompt, the images and what a detector
sees in them; not a VLM) and the offline embedder, replays them strictly (all
must match), runs what-ifs (a smaller retrieval TopK, CoDe-VLM off) whose
changed requests the stand-in answers, evaluates the logs, and writes a Rerun
recording. Then one GOAT lifelong episode (``--goat-subgoals``, default 3:
a category, a language and an image goal, with a small step budget) is recorded,
replayed strictly, evaluated per subgoal and viewed. It prints
where each file went and what to run next. It replaces its own previous
output in --out and nothing else: a folder it did not make is never emptied.
"""

from __future__ import annotations

import argparse
import errno
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2

from doraemon_replay.cli.common import (
    add_config_flags,
    add_debug_flag,
    config_from,
    non_negative_int,
    positive_int,
)
from doraemon_replay.errors import CheckFailed, InputError, UsageError
from doraemon_replay.files.outputs import output_error, write_bytes

if TYPE_CHECKING:
    from doraemon_replay.config import Config

MARKER = ".doraemon-demo"
# The GOAT episode's budgets: a few subgoals stay quick (``--set goat.*`` overrides them).
DEMO_GOAT = ("goat.max_steps_per_subgoal=15", "goat.max_steps=45")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--house-seed", type=non_negative_int, default=3, metavar="S")
    p.add_argument("--episodes", type=positive_int, default=3, metavar="N",
                   help="episodes to record (default: 3)")
    p.add_argument("--goat-subgoals", type=non_negative_int, default=3, metavar="N",
                   help="subgoals of the GOAT episode, 0 to 10 (0: none; default: 3)")
    p.add_argument("--out", default="demo-output", metavar="DIR",
                   help="output folder (default: demo-output)")
    add_config_flags(p)
    add_debug_flag(p)


def prepare_out(out: Path) -> None:
    """Make ``out`` empty, but only if it is missing, empty, or a previous demo's output."""
    if out.exists():
        if not out.is_dir():
            raise InputError(f"{out} exists and is not a folder; choose another --out")
        if any(out.iterdir()) and not (out / MARKER).exists():
            raise InputError(f"{out} holds files the demo did not write; choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    write_bytes(out / MARKER, b"written by 'doraemon demo'; the next demo run replaces it\n",
                force=True)


def run(args: argparse.Namespace) -> int:
    # Everything the demo writes is under --out: any OS error (a read-only or full disk) is
    # that folder's, in one line.
    try:
        return _demo(args)
    except OSError as exc:
        raise output_error(Path(args.out), exc) from None


def _demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from doraemon_replay.config import standin_label
    from doraemon_replay.replay.strict import replay_log
    from doraemon_replay.replay.whatif import whatif_log
    from doraemon_replay.sim.houses import open_house
    from doraemon_replay.world.goat import MAX_SUBGOALS
    from doraemon_replay.world.topdown import render_topdown
    from recorders.sim_record import record_new
    from recorders.task import RecordJob

    if args.goat_subgoals > MAX_SUBGOALS:
        raise UsageError(f"--goat-subgoals must be 0 to {MAX_SUBGOALS}, got {args.goat_subgoals}")
    config = config_from(args)
    goat_config = config_from(argparse.Namespace(**{**vars(args), "overrides": [
        *DEMO_GOAT, *args.overrides]}))
    out = Path(args.out)
    house = open_house(config, house_seed=args.house_seed)  # a bad seed fails before any write
    prepare_out(out)
    logs_dir = out / "logs"
    logs_dir.mkdir()
    if not cv2.imwrite(str(out / "house.png"), render_topdown(house.spec, goal_ids=())):
        raise OSError(errno.EIO, "the map image could not be written", str(out / "house.png"))
    print(f"[1/6] house {args.house_seed}: {len(house.spec.rooms)} rooms, "
          f"{len(house.spec.objects)} objects -> {out / 'house.png'}")
    logs = []
    rows = []
    for index in tqdm(range(args.episodes), desc="[2/6] record", unit="ep"):
        res = record_new(RecordJob(args.house_seed, index, str(logs_dir), config.to_dict()))
        logs.append(Path(res.path))
        rows.append(res)
    for r in rows:
        print("\n".join("      " + line for line in r.lines()))
    print(f"      vlm = standin:{standin_label(config.vlm)}: the offline stand-in, not a VLM")
    reports = [replay_log(p) for p in tqdm(logs, desc="[3/6] replay", unit="log")]
    for rep in reports:
        print(f"      {rep.path.name}: " + ("all " + str(rep.steps) + " steps match" if rep.ok
                                            else "DIVERGED: " + (rep.first.describe() if rep.first else "")))
    print("[4/6] what-ifs along the logged trajectories (changed requests answered by the "
          "stand-in): a smaller retrieval TopK, and CoDe-VLM off")
    for p in logs:
        for setting in (["retrieval.top_k=2"], ["ablation.code_vlm=false"]):
            lines = whatif_log(p, setting, vlm="standin").lines()
            print("\n".join("      " + ln for ln in lines))
    print("[5/6] evaluate and view")
    written = _evaluate(logs, out)
    goat = None
    if args.goat_subgoals:
        goat, goat_written = _goat(args.house_seed, args.goat_subgoals, goat_config, out)
        written += goat_written
    else:
        print("[6/6] GOAT: skipped (--goat-subgoals 0)")
    print(f"\nwrote {out}/house.png, {out}/logs/*.mcap, " + ", ".join(written))
    print("next:")
    print(f"  doraemon replay {logs_dir}/*.mcap")
    print(f"  doraemon doctor {logs[0]}")
    print(f"  doraemon sweep {logs_dir}/*.mcap --grid retrieval.top_k=4,8,12 --out sweep.parquet")
    print(f"  doraemon eval {logs_dir}/*.mcap --plots plots/")
    print(f"  rerun {out}/demo_0.rrd    # or: rerun {logs[0]} (the standard schemas alone)")
    if goat is not None:
        print(f"  doraemon eval {goat.path} --subgoals subgoals.parquet")
        print(f"  rerun {out}/goat.rrd    # the subgoals on the timeline, goal text and image")
    if not all(r.ok for r in reports) or (goat is not None and not goat.ok):
        raise CheckFailed("a demo log did not replay exactly")
    return 0


def _goat(house_seed: int, subgoals: int, config: Config, out: Path) -> tuple[Any, list[str]]:
    """Record, replay, evaluate per subgoal and view one GOAT episode; its replay report and
    the files written."""
    from tqdm import tqdm

    from doraemon_replay.log.doctor import check
    from doraemon_replay.replay.strict import replay_log
    from evaluators.subgoals import by_subgoal_index, kind_summary, subgoal_table
    from recorders.sim_record import record_new
    from recorders.task import RecordJob

    print(f"[6/6] GOAT: one lifelong episode of {subgoals} subgoals in house {house_seed} "
          f"(at most {config.goat.max_steps_per_subgoal} steps each, "
          f"{config.goat.max_steps} in all): record, replay, evaluate per subgoal, view")
    goat_dir = out / "goat"
    with tqdm(total=3, desc="[6/6] goat", unit="stage") as bar:
        res = record_new(RecordJob(house_seed, 0, str(goat_dir), config.to_dict(), task="goat",
                                   subgoals=subgoals))
        path = Path(res.path)
        bar.update(1)
        report = replay_log(path)
        health = check(path).status
        bar.update(1)
        table = subgoal_table([path])
        table.to_parquet(out / "subgoals.parquet", index=False)
        bar.update(1)
    print("\n".join("      " + line for line in res.lines()))
    verdict = f"all {report.steps} steps match" if report.ok else "DIVERGED: " + (
        report.first.describe() if report.first else f"doraemon replay {path}")
    print(f"      replay: {verdict}; doctor: {health}")
    shown = table[["subgoal", "kind", "goal", "success", "spl", "steps",
                   "retrieval_followed_rate"]]
    print("      per subgoal (eval --subgoals):")
    print("\n".join("        " + ln for ln in shown.to_string(
        index=False, float_format=lambda v: f"{v:.2f}").splitlines()))
    print("      per goal kind (the shape of the paper's Table 1(b); a stand-in's numbers on a "
          "MuJoCo house):")
    print("\n".join("        " + ln for ln in kind_summary(table).to_string(
        index=False, float_format=lambda v: f"{v:.1f}").splitlines()))
    earlier = by_subgoal_index(table)["top node from earlier subgoals (%)"].tolist()
    print("      best retrieved node recorded during an earlier subgoal (%), per subgoal: "
          + ", ".join("-" if v != v else f"{v:.0f}" for v in earlier))
    written = [f"{goat_dir}/{path.name}", f"{out}/subgoals.parquet"]
    try:
        from doraemon_replay.viz.rerun_view import build

        build([path], save=out / "goat.rrd", spawn=False, compare=False)
        written.append(f"{out}/goat.rrd")
    except UsageError as exc:
        print(f"      (Rerun recording skipped: {exc})")
    return report, written


def _evaluate(logs: list[Path], out: Path) -> list[str]:
    """The eval table, its Parquet file and plots, and the Rerun recording; the files written."""
    import pandas as pd

    from evaluators.logs import evaluate_row
    from evaluators.table import format_summary, summarise

    evaluated = [evaluate_row(p) for p in logs]
    rows = pd.DataFrame([r for r, _, _ in evaluated])
    rows.to_parquet(out / "results.parquet", index=False)
    summary = summarise(rows, ["vlm_backend", "config_hash"])
    print("\n".join("      " + ln for ln in format_summary(summary, None, [
        "AORI paper: visible-region variant (grid 0.1 m); AORI position: the authors' code's "
        "variant (0.2 m grid, 0.6 m disk). vlm = standin: a stand-in's numbers on MuJoCo "
        "houses, not a VLM's."]).splitlines()))
    written = [f"{out}/results.parquet"]
    try:
        from evaluators import plots

        (out / "plots").mkdir()
        for path, (row, res, meta) in zip(logs, evaluated, strict=True):
            plots.trajectory(out / "plots", path.name, {**res, "success": row["success"]},
                             meta.house, meta.goal_ids)
            plots.series(out / "plots", path.name, res, meta.stuck_threshold)
        plots.group_bars(out / "plots", summary, ["vlm_backend", "config_hash"])
        written.append(f"{out}/plots/*.png")
    except UsageError as exc:
        print(f"      (plots skipped: {exc})")
    try:
        from doraemon_replay.viz.rerun_view import build

        build(logs, save=out / "demo.rrd", spawn=False, compare=False)
        written.append(f"{out}/demo_*.rrd" if len(logs) > 1 else f"{out}/demo.rrd")
    except UsageError as exc:
        print(f"      (Rerun recording skipped: {exc})")
    return written
