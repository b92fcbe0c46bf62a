"""A top-down thumbnail of one episode as a small SVG: the house's walls and objects from the
log's scene spec (targets magenta), the cells visited more than once shaded orange, the path,
the start (green) and the stop point (black square).

Written by hand rather than through matplotlib: a thumbnail is a few hundred shapes, and a
string of them is about a millisecond and a few kilobytes where a matplotlib figure is tens
of milliseconds and tens of kilobytes, which is what keeps a report of 100 logs fast and
under its size budget.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from doraemon_replay.world.parts import house_parts
from doraemon_replay.world.spec import HouseSpec
from evaluators.plots import revisit_grid

CELL = 0.2  # metres: the revisit grid, as eval --plots shades it


def _n(v: float) -> str:
    return f"{v:.2f}".rstrip("0").rstrip(".")


def trajectory_svg(path_xy: Sequence[Sequence[float]], house: Mapping[str, Any] | None,
                   goal_ids: Sequence[int] = (), *, width: int = 160) -> str:
    """The thumbnail's SVG document, ``width`` pixels wide (y up, as the plots draw it)."""
    path = [(float(p[0]), float(p[1])) for p in path_xy]
    shapes: list[str] = []
    xs = [x for x, _ in path]
    ys = [y for _, y in path]
    if house:
        for p in house_parts(HouseSpec.from_dict(dict(house))):
            if p.kind == "floor":
                continue
            fill = ("#e000e0" if p.owner in goal_ids else
                    "#" + "".join(f"{int(255 * c):02x}" for c in p.rgba[:3])
                    if p.kind == "object" else "#505050")
            if p.shape == "box":
                c, s = math.cos(p.yaw), math.sin(p.yaw)
                pts = [(p.x + c * dx - s * dy, p.y + s * dx + c * dy) for dx, dy in
                       ((-p.half[0], -p.half[1]), (p.half[0], -p.half[1]),
                        (p.half[0], p.half[1]), (-p.half[0], p.half[1]))]
                xs += [x for x, _ in pts]
                ys += [y for _, y in pts]
                shapes.append(f'<polygon fill="{fill}" points="'
                              + " ".join(f"{_n(x)},{_n(-y)}" for x, y in pts) + '"/>')
            else:
                xs += [p.x - p.half[0], p.x + p.half[0]]
                ys += [p.y - p.half[0], p.y + p.half[0]]
                shapes.append(f'<circle fill="{fill}" cx="{_n(p.x)}" cy="{_n(-p.y)}" '
                              f'r="{_n(p.half[0])}"/>')
    for (i, j), n in revisit_grid(path, CELL).items():
        if n > 1:
            shapes.append(f'<rect fill="orange" fill-opacity="{min(0.8, 0.25 * (n - 1)):.2f}" '
                          f'x="{_n(i * CELL)}" y="{_n(-(j + 1) * CELL)}" width="{CELL}" '
                          f'height="{CELL}"/>')
    if path:
        shapes.append('<polyline fill="none" stroke="#1060d0" stroke-width="0.08" points="'
                      + " ".join(f"{_n(x)},{_n(-y)}" for x, y in path) + '"/>')
        (x0, y0), (x1, y1) = path[0], path[-1]
        shapes.append(f'<circle fill="green" cx="{_n(x0)}" cy="{_n(-y0)}" r="0.15"/>')
        shapes.append(f'<rect fill="black" x="{_n(x1 - 0.15)}" y="{_n(-y1 - 0.15)}" '
                      'width="0.3" height="0.3"/>')
    if not xs:
        xs, ys = [0.0, 1.0], [0.0, 1.0]
    pad = 0.2
    x_lo, x_hi, y_lo, y_hi = min(xs) - pad, max(xs) + pad, min(ys) - pad, max(ys) + pad
    w, h = max(x_hi - x_lo, 0.1), max(y_hi - y_lo, 0.1)
    height = max(1, round(width * h / w))
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'viewBox="{_n(x_lo)} {_n(-y_hi)} {_n(w)} {_n(h)}">'
            f'<rect fill="#f4f1ea" x="{_n(x_lo)}" y="{_n(-y_hi)}" width="{_n(w)}" '
            f'height="{_n(h)}"/>' + "".join(shapes) + "</svg>")
