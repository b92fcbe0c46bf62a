"""Figures people would rather look at than read (matplotlib, non-interactive backend).

- ``trajectory_<log>.png``: the house from the log's scene spec, the path, revisited cells shaded;
- ``series_<log>.png``: both AORIs and the stuck score (with its threshold) over steps;
- ``groups.png``: SR and SPL per group.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from doraemon_replay.errors import UsageError
from doraemon_replay.world.parts import house_parts
from doraemon_replay.world.spec import HouseSpec


def _plt() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise UsageError("plots need matplotlib: pip install 'doraemon-replay[plots]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 100, "font.size": 8, "svg.hashsalt": "doraemon"})
    return plt


def revisit_grid(path: Sequence[tuple[float, float]], cell: float = 0.2) -> dict[tuple[int, int], int]:
    """How many separate visits each cell of a polyline got (consecutive samples count once)."""
    counts: dict[tuple[int, int], int] = {}
    last: tuple[int, int] | None = None
    for (x0, y0), (x1, y1) in itertools.pairwise(path):
        n = max(1, math.ceil(math.hypot(x1 - x0, y1 - y0) / (cell / 3)))
        for t in np.linspace(0, 1, n + 1):
            c = (math.floor((x0 + t * (x1 - x0)) / cell), math.floor((y0 + t * (y1 - y0)) / cell))
            if c != last:
                counts[c] = counts.get(c, 0) + 1
                last = c
    return counts


def figure_names(paths: Sequence[str | Path]) -> list[str]:
    """A distinct name per log for its figures: the log's base name, or, for logs that share
    one (``a/run.mcap`` and ``b/run.mcap``), as many parent folders as tell them apart
    (``a_run``, ``b_run``); the same path twice gets a number."""
    parts = [[*Path(p).parent.parts, Path(p).stem] for p in paths]
    names = [ps[-1] for ps in parts]
    for depth in range(2, max((len(ps) for ps in parts), default=1) + 1):
        clash = {n for n in names if names.count(n) > 1}
        if not clash:
            break
        names = ["_".join(ps[-depth:]).strip("/") if n in clash else n
                 for n, ps in zip(names, parts, strict=True)]
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out


def trajectory(out: Path, name: str, result: Mapping[str, Any], house: Mapping[str, Any] | None,
               goal_ids: Sequence[int] = ()) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 4))
    if house:
        spec = HouseSpec.from_dict(dict(house))
        for p in house_parts(spec):
            if p.kind == "floor":
                continue
            color = "#e000e0" if p.owner in goal_ids else (p.rgba[:3] if p.kind == "object"
                                                           else "#505050")
            if p.shape == "box":
                c, s = math.cos(p.yaw), math.sin(p.yaw)
                corners = [(p.x + c * dx - s * dy, p.y + s * dx + c * dy) for dx, dy in
                           ((-p.half[0], -p.half[1]), (p.half[0], -p.half[1]),
                            (p.half[0], p.half[1]), (-p.half[0], p.half[1]))]
                ax.add_patch(plt.Polygon(corners, closed=True, color=color, lw=0))
            else:
                ax.add_patch(plt.Circle((p.x, p.y), p.half[0], color=color, lw=0))
    path = [(float(p[0]), float(p[1])) for p in result.get("path_xy", [])]
    cell = 0.2
    for (i, j), n in revisit_grid(path, cell).items():
        if n > 1:
            ax.add_patch(plt.Rectangle((i * cell, j * cell), cell, cell, color="orange",
                                       alpha=min(0.8, 0.25 * (n - 1)), lw=0))
    if path:
        xy = np.array(path)
        ax.plot(xy[:, 0], xy[:, 1], "-", color="#1060d0", lw=1.2)
        ax.plot(*xy[0], "o", color="green", ms=5, label="start")
        ax.plot(*xy[-1], "s", color="black", ms=5, label="end")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_title(f"{name}\nsuccess={result.get('success')}  revisited cells shaded", fontsize=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=6)
    target = out / f"trajectory_{Path(name).stem}.png"
    fig.tight_layout()
    fig.savefig(target, metadata={"Software": None})
    plt.close(fig)
    return target


def series(out: Path, name: str, result: Mapping[str, Any], threshold: float) -> Path:
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(5, 3.6), sharex=True)
    pos = result.get("aori_position_series") or []
    pap = result.get("aori_paper_series") or []
    a1.plot(range(len(pos)), pos, label="AORI position (code)")
    if pap:
        a1.plot(range(len(pap)), pap, label="AORI paper (visible region)")
    a1.set_ylim(0, 1.05)
    a1.set_ylabel("AORI (lower is better)")
    a1.legend(fontsize=6)
    scores = [np.nan if s is None else s for s in result["stuck"]["scores"]]
    a2.step(range(len(scores)), scores, where="post", label="stuck score")
    a2.axhline(threshold, color="red", ls="--", lw=0.8, label=f"threshold {threshold:g}")
    for spell in result["stuck"]["spells"]:
        a2.axvspan(spell["start"], spell["end"] + 1, color="red", alpha=0.15)
    a2.set_ylabel("score")
    a2.set_xlabel("step")
    a2.legend(fontsize=6)
    a1.set_title(Path(name).stem, fontsize=8)
    target = out / f"series_{Path(name).stem}.png"
    fig.tight_layout()
    fig.savefig(target, metadata={"Software": None})
    plt.close(fig)
    return target


def group_bars(out: Path, summary: Any, by: Sequence[str]) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3))
    labels = ["/".join(str(r[c]) for c in by if c in summary.columns) or "all"
              for _, r in summary.iterrows()]
    x = np.arange(len(labels))
    ax.bar(x - 0.2, summary["SR (%)"].fillna(0), 0.4, label="SR (%)")
    ax.bar(x + 0.2, summary["SPL (%)"].fillna(0), 0.4, label="SPL (%)")
    ax.set_xticks(x, [lb[:28] for lb in labels], rotation=15, ha="right", fontsize=6)
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    ax.set_title("success rate and SPL per group", fontsize=8)
    target = out / "groups.png"
    fig.tight_layout()
    fig.savefig(target, metadata={"Software": None})
    plt.close(fig)
    return target
