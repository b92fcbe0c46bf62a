"""The README's Numbers table, generated from ``bench/results.json`` (``make bench`` writes it).

Example:

    python bench/readme_table.py            # exit 1 when the README disagrees with the results
    python bench/readme_table.py --write    # rewrite the table in README.md

The table lives between ``<!-- numbers:begin -->`` and ``<!-- numbers:end -->``;
``tests/test_bench_readme.py`` fails when the two disagree.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results.json"
README = ROOT / "README.md"
BEGIN, END = "<!-- numbers:begin -->", "<!-- numbers:end -->"

# (label, format over the figures' values, figure names, target)
ROWS: list[tuple[str, str, tuple[str, ...], str]] = [
    ("sim steps/s at 640x360 (RGB + depth + segmentation + move)", "{:.0f}",
     ("sim_steps_per_s_640x360",), ">= 30"),
    ("sim steps/s at 320x180", "{:.0f}", ("sim_steps_per_s_320x180",), ""),
    ("house generation with validation / `MjSpec.compile`", "{:.2f} s / {:.3f} s",
     ("house_generate_s", "house_compile_s"), "compile < 0.2 s"),
    ("geodesic field (Dijkstra, 5 cm grid)", "{:.3f} s", ("geodesic_field_s",), ""),
    ("peak memory of a 40-step episode at 640x360", "{:.0f} MiB",
     ("episode_40_steps_peak_rss_mib",), "< 1 GiB"),
    ("the whole `Agent.step` as replay runs it at 640x360 (cached answers, logged embeddings)",
     "{:.2f} ms", ("agent_step_ms_as_replayed_640x360",), "< 3 ms"),
    ("the same, CPU time of the agent's thread (what the step costs on a shared machine)",
     "{:.2f} ms", ("agent_step_cpu_ms_as_replayed_640x360",), ""),
    ("retrieval at 100 / 1 000 / 10 000 nodes", "{:.1f} / {:.1f} / {:.1f} ms",
     ("retrieval_ms_100_nodes", "retrieval_ms_1000_nodes", "retrieval_ms_10000_nodes"),
     "< 10 ms at 10 000"),
    ("hierarchy rebuild at 100 / 1 000 / 2 000 / 10 000 nodes",
     "{:.3f} / {:.3f} / {:.3f} / {:.3f} s",
     ("hierarchy_rebuild_s_100_nodes", "hierarchy_rebuild_s_1000_nodes",
      "hierarchy_rebuild_s_2000_nodes", "hierarchy_rebuild_s_10000_nodes"), "< 0.1 s at 10 000"),
    ("the same rebuild as the agent runs it (unchanged tiles reused) at 100 / 1 000 / 2 000 / "
     "10 000 nodes", "{:.3f} / {:.3f} / {:.3f} / {:.3f} s",
     ("hierarchy_rebuild_s_100_nodes_as_the_agent_runs_it",
      "hierarchy_rebuild_s_1000_nodes_as_the_agent_runs_it",
      "hierarchy_rebuild_s_2000_nodes_as_the_agent_runs_it",
      "hierarchy_rebuild_s_10000_nodes_as_the_agent_runs_it"), "flat per step"),
    ("log bytes per step at 640x360: format 1.3 (raw RGB and depth) / the same steps in 1.2 "
     "(PNG RGB) / in 1.0 (PNG RGB and depth)", "{:.1f} KB / {:.1f} KB / {:.1f} KB",
     ("log_bytes_per_step_640x360", "log_bytes_per_step_640x360_format_1_2",
      "log_bytes_per_step_640x360_format_1_0"), "< 64.6 KB (1.2's)"),
    ("record overhead (same episode, recording on / off: median over 15 adjacent pairs)",
     "{:.3f}", ("record_overhead_ratio",), "< 1.05"),
    ("the same in CPU time / the best run of each kind set against each other",
     "{:.3f} / {:.3f}", ("record_overhead_cpu_ratio", "record_overhead_ratio_best_of_each"), ""),
    ("summary-only read of 1 000 logs", "{:.2f} s", ("summary_read_1000_logs_s",), ""),
    ("peak memory reading a 40-step / 500-step log", "{:.0f} / {:.0f} MiB",
     ("read_peak_rss_mib_40_steps", "read_peak_rss_mib_500_steps"), "flat"),
    ("strict replay at 640x360 (`doraemon replay`, marginal per step)", "{:.0f} steps/s ({:.2f} ms)",
     ("replay_steps_per_s_640x360", "replay_ms_per_step_640x360"), ">= 150 steps/s"),
    ("read + decode of the same logs' RGB and depth (mcap, protobuf, OpenCV; a fresh process)",
     "{:.2f} ms",
     ("read_decode_rgb_depth_ms_per_step_640x360",), ""),
    ("strict replay / that read + decode", "{:.2f}x", ("replay_vs_read_ratio",), "<= 2.5x"),
    ("the same in CPU time: replay / read + decode", "{:.2f} ms / {:.2f} ms = {:.2f}x",
     ("replay_cpu_ms_per_step_640x360", "read_decode_rgb_depth_cpu_ms_per_step_640x360",
      "replay_vs_read_cpu_ratio"), ""),
    ("`doraemon eval` with / without the paper AORI (marginal per step)", "{:.2f} / {:.2f} ms",
     ("eval_paper_aori_ms_per_step", "eval_no_paper_aori_ms_per_step"), ""),
    ("read + decode of the depth images alone (a fresh process)", "{:.2f} ms",
     ("read_decode_depth_ms_per_step_640x360",), ""),
    ("eval with the paper AORI / that depth read", "{:.2f}x",
     ("eval_paper_aori_vs_depth_read_ratio",), "<= 1.3x"),
    ("the same in CPU time: eval with the paper AORI / depth read",
     "{:.2f} ms / {:.2f} ms = {:.2f}x",
     ("eval_paper_aori_cpu_ms_per_step", "read_decode_depth_cpu_ms_per_step_640x360",
      "eval_paper_aori_vs_depth_read_cpu_ratio"), ""),
    ("`doraemon eval` of {eval_logs:.0f} logs ({eval_logs_steps:.0f} steps) with the paper AORI",
     "{:.1f} s", ("eval_logs_s",), ""),
    ("what-if rate", "{:.1f} log x setting / s", ("whatif_runs_per_s",), ""),
    ("peak memory of a strict replay over 100 logs", "{:.0f} MiB",
     ("replay_100_logs_peak_rss_mib",), "< 1 GiB"),
    ("`.rrd` of a {view_rrd_steps:.0f}-step episode", "{:.2f} s, {:.1f} MB",
     ("view_rrd_s", "view_rrd_mb"), "< 2 s"),
    ("`doraemon report` of 100 logs (the page's size)", "{:.1f} s, {:.2f} MB",
     ("report_100_logs_s", "report_100_logs_mb"), "< 10 s, < 5 MB"),
    ("ROS 2 import, 640x480 RGB + depth at 15 Hz for 60 s ({ros2_import_bag_mb:.0f} MB bag)",
     "{:.0f} msg/s, {:.1f} MB/s", ("ros2_import_messages_per_s", "ros2_import_mb_per_s"), ""),
]
KB = {"log_bytes_per_step_640x360", "log_bytes_per_step_640x360_format_1_2",
      "log_bytes_per_step_640x360_format_1_0"}


def _value(results: dict[str, Any], name: str) -> float:
    v = float(results[name]["value"])
    return v / 1000.0 if name in KB else v


def table(results: dict[str, Any]) -> str:
    """The Markdown block (markers included) for these results."""
    values = {k: float(v["value"]) for k, v in results.items() if not k.startswith("_")}
    m = results.get("_machine", {})
    load = ", ".join(str(x) for x in m.get("load_average_1_5_15_min", []))
    lines = [
        BEGIN,
        f"`make bench` on {m.get('cores', '?')} cores ({m.get('cpu', '?')}), Python "
        f"{m.get('python', '?')}, {m.get('date_utc', '?')}, load average {load or '?'} "
        "(1, 5, 15 min). Every figure comes from that one run "
        "(`bench/results.json`, with the library versions); this table is generated from it "
        "by `python bench/readme_table.py --write`. Compare ratios, not absolute times, "
        "across machines.",
        "",
        "| figure | value | target |",
        "|---|---|---|",
    ]
    for label, fmt, names, target in ROWS:
        if not all(n in results for n in names):
            continue
        text = fmt.format(*(_value(results, n) for n in names))
        lines.append(f"| {label.format(**values)} | {text} | {target} |")
    lines.append(END)
    return "\n".join(lines)


def readme_block(readme: str) -> str:
    start, end = readme.find(BEGIN), readme.find(END)
    if start < 0 or end < 0:
        raise SystemExit(f"{README}: no {BEGIN} ... {END} block")
    return readme[start:end + len(END)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true", help="rewrite the table in README.md")
    args = p.parse_args(argv)
    results = json.loads(RESULTS.read_text())
    readme = README.read_text()
    want = table(results)
    have = readme_block(readme)
    if args.write:
        README.write_text(readme.replace(have, want))
        print(f"wrote the Numbers table of {README}")
        return 0
    if have != want:
        print(f"{README}: the Numbers table disagrees with {RESULTS}; run "
              "'python bench/readme_table.py --write'")
        return 1
    print("README Numbers table == bench/results.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
