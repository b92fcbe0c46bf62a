"""The viewer's layout: camera and depth, the top-down map, plots by scale, the VLM text.

It shows the ``step`` timeline. Rerun 0.47 took the play state out of the
blueprint (it is set on a running viewer now, or by the ``#when=`` fragment of
a web viewer's address, which :mod:`doraemon_replay.viz.web` adds), and no
blueprint can place the time cursor, so a replay's first divergence is marked:
the time panel's selection starts there, and ``replay/diverged`` steps up in
the decision plot. A GOAT log (``goat``) adds the goal image beside depth and
segmentation, the goal text and the subgoal rows above the plots, and the
subgoal index as a plot of its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from doraemon_replay.viz.series import PLOTS


def entities(prefixes: Sequence[str], *, goat: bool = False) -> list[str]:
    """The entity paths (roots of subtrees) the blueprint's views show, for checks."""
    out = []
    for p in prefixes:
        out += [f"/{p}camera/rgb", f"/{p}camera/depth", f"/{p}camera/segmentation", f"/{p}map",
                f"/{p}world", f"/{p}vlm", f"/{p}vlm/exchange", f"/{p}agent/events",
                f"/{p}agent/knowledge_graph"]
        out += [f"/{p}metrics/{plot.group}" for plot in PLOTS]
        if goat:
            out += [f"/{p}goal/image", f"/{p}goal/text", f"/{p}goal/events", f"/{p}goal/index"]
    return out


def blueprint(prefixes: Sequence[str], *, first_divergence: int | None = None,
              last_step: int | None = None, goat: bool = False) -> Any:
    import rerun.blueprint as rrb

    columns = []
    for p in prefixes:
        small = [rrb.Spatial2DView(origin=f"{p}camera/depth", name=f"{p}depth"),
                 rrb.Spatial2DView(origin=f"{p}camera/segmentation", name=f"{p}segmentation")]
        if goat:
            small.append(rrb.Spatial2DView(origin=f"{p}goal/image", name=f"{p}goal image"))
        columns.append(rrb.Vertical(
            rrb.Spatial2DView(origin=f"{p}camera/rgb", name=f"{p}camera + arrows (chosen green)"),
            rrb.Horizontal(*small),
            rrb.Tabs(rrb.Spatial2DView(origin=f"{p}map", name=f"{p}map (top-down)"),
                     rrb.Spatial3DView(origin=f"{p}world", name=f"{p}3D")),
            row_shares=[3, 2, 5]))
    plots = []
    for plot in PLOTS:
        contents = [f"{p}metrics/{plot.group}/**" for p in prefixes]
        if plot.group == "stuck":
            contents.append("whatif/**")
        if plot.group == "decision":
            contents.append("replay/**")
        plots.append(rrb.TimeSeriesView(
            origin="/", contents=contents, name=plot.title,
            axis_y=rrb.ScalarAxis(range=plot.y_range, zoom_lock=False) if plot.y_range else None,
            plot_legend=rrb.PlotLegend(corner="LeftTop")))
    text = rrb.Tabs(
        *[rrb.TextLogView(origin=f"{p}vlm", name=f"{p}VLM") for p in prefixes],
        *[rrb.TextDocumentView(origin=f"{p}vlm/exchange", name=f"{p}prompt + answer")
          for p in prefixes],
        *[rrb.TextLogView(origin=f"{p}agent", name=f"{p}events") for p in prefixes],
        rrb.TextDocumentView(origin=f"{prefixes[0]}agent/knowledge_graph",
                             name="knowledge graph"),
        rrb.TextLogView(origin="replay", name="replay"),
        rrb.TextLogView(origin="whatif", name="what-if"))
    if goat:
        plots.append(rrb.TimeSeriesView(origin="/", contents=[f"{p}goal/index" for p in prefixes],
                                        name="subgoal index (its steps: the subgoal boundaries)",
                                        plot_legend=rrb.PlotLegend(corner="LeftTop")))
        goal = rrb.Horizontal(
            *[rrb.TextDocumentView(origin=f"{p}goal/text", name=f"{p}goal") for p in prefixes],
            rrb.Tabs(*[rrb.TextLogView(origin=f"{p}goal", name=f"{p}subgoals")
                       for p in prefixes]),
            column_shares=[2 * len(prefixes), 3])
        side = rrb.Vertical(goal, rrb.Vertical(*plots), text, row_shares=[1, 3, 2])
    else:
        side = rrb.Vertical(rrb.Vertical(*plots), text, row_shares=[3, 2])
    selection = None
    if first_divergence is not None:
        selection = rrb.components.AbsoluteTimeRange(
            min=first_divergence, max=max(first_divergence, last_step or first_divergence))
    return rrb.Blueprint(
        rrb.Horizontal(*columns, side, column_shares=[4] * len(columns) + [5]),
        rrb.TimePanel(timeline="step", state="collapsed",
                      time_selection=selection),
        collapse_panels=True)
