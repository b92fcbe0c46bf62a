"""The goal stage (GOAT logs): subgoal boundaries, the goal text and image, retrieval per subgoal.

Only a GOAT log (metadata ``task_kind`` = ``goat`` with its ``tasks``) gets
these entities; an ObjectNav log views exactly as before.

- ``goal/events``: a text-log row at each subgoal's first step ("subgoal 2
  (image): goal image of chair #12 — start") and at its last step ("... end:
  success (agent_stop, 9 steps, SPL 0.41)"); subgoals the episode's budget
  skipped, at the last step;
- ``goal/text``: a markdown document, current for every step of its subgoal:
  the goal, what the agent is told, the outcome;
- ``goal/image``: the image goal's frame (from ``/doraemon/subgoal/image``),
  shown while its subgoal is active and cleared when a non-image subgoal starts;
- ``goal/index``: the subgoal index as a step series (its steps are the
  boundaries on the timeline);
- ``map/goal``: a ring around the current subgoal's target instance(s) on the map;
- ``map/retrieved/subgoal_K/NNN``: every memory node retrieved during subgoal
  ``K`` (in pieces of :data:`PIECE` nodes, rewritten only while they grow),
  a dot beside the node coloured by ``K`` at clock position ``K``
  (:func:`mark_position`), so a node retrieved for several subgoals carries one
  dot per subgoal; each label says where the node was recorded (an earlier
  subgoal: memory kept across subgoals paying off).
"""

from __future__ import annotations

import math
from typing import Any

from doraemon_replay.log import schema as topics
from doraemon_replay.log.codecs import image_pixels
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import GoatTask, SubgoalRecord
from doraemon_replay.viz.bundles import StepBundle
from doraemon_replay.viz.camera import MEDIA_TYPES
from doraemon_replay.viz.map import xy
from doraemon_replay.viz.memory import MemoryStage
from doraemon_replay.world.spec import HouseSpec

PIECE = 64  # retrieved nodes per entity of one subgoal
# One colour per subgoal index (a GOAT episode has at most 10), apart from the map's own
# colours (nodes yellow, retrieval green, targets magenta, robot blue).
SUBGOAL_COLORS = ((255, 140, 0), (0, 170, 255), (220, 30, 30), (150, 60, 230), (40, 40, 40),
                  (255, 100, 190), (0, 150, 140), (160, 110, 40), (120, 120, 255), (190, 190, 0))
GOAL = (255, 0, 140)
MARK_OFFSET = 0.22  # metres from the node: one clock position per subgoal index
MARK_RADIUS = 0.07
GOAL_RING = 0.4  # metres: the ring drawn around the current subgoal's target instance(s)


def mark_position(x: float, y: float, index: int) -> list[float]:
    """Where subgoal ``index``'s mark of the node at world ``(x, y)`` sits on the map: beside
    the node at clock position ``index`` (0 at twelve o'clock, then clockwise, ten places),
    so a node retrieved for several subgoals carries one coloured dot per subgoal."""
    u, v = xy(x, y)
    a = 2 * math.pi * (index % len(SUBGOAL_COLORS)) / len(SUBGOAL_COLORS)
    return [u + MARK_OFFSET * math.sin(a), v - MARK_OFFSET * math.cos(a)]  # map +y is down


def ring(x: float, y: float) -> list[list[float]]:
    u, v = xy(x, y)
    return [[u + GOAL_RING * math.cos(a), v + GOAL_RING * math.sin(a)]
            for a in (2 * math.pi * t / 24 for t in range(25))]


def goal_ids(log: EpisodeLog) -> set[int]:
    """Every subgoal's target instances (the map labels them all as targets)."""
    return {int(i) for t in log.goat_tasks for i in t.object_ids}


def subgoal_color(index: int) -> tuple[int, int, int]:
    return SUBGOAL_COLORS[index % len(SUBGOAL_COLORS)]


def outcome_text(record: SubgoalRecord) -> str:
    """``success (agent_stop, 9 steps, SPL 0.41)`` from a ``/doraemon/subgoal`` record."""
    spl = record.spl
    verdict = "success" if record.success else "failure"
    return (f"{verdict} ({record.outcome}, {record.steps} steps"
            + ("" if spl is None else f", SPL {float(spl):.2f}") + ")")


class GoalStage:
    """Draws a GOAT log's subgoals; :meth:`of` gives ``None`` for any other log."""

    def __init__(self, rr: Any, rec: Any, prefix: str, tasks: list[GoatTask],
                 records: list[SubgoalRecord], images: list[Any],
                 objects: dict[int, tuple[float, float, str]], memory: MemoryStage) -> None:
        self.rr, self.rec, self.p = rr, rec, prefix
        self.tasks = {k if t.index is None else t.index: t for k, t in enumerate(tasks)}
        self.records = {r.index: r for r in records}
        # The goal images are written in the order of the image subgoals that started.
        image_subgoals = [k for k in sorted(self.tasks) if self.tasks[k].kind == "image"]
        self.images = dict(zip(image_subgoals, images, strict=False))
        self.objects = objects
        self.memory = memory
        self.current: int | None = None
        self.ended: set[int] = set()
        self.showing_image = False
        self.node_subgoal: dict[int, int] = {}  # node id -> the subgoal it was recorded in
        self.retrieved: dict[int, dict[int, list[tuple[int, int]]]] = {}  # k -> piece -> nodes
        self.seen: dict[int, set[int]] = {}
        self.steps: list[int] = []
        self.times: list[int] = []
        self.index: list[float] = []

    @classmethod
    def of(cls, rr: Any, rec: Any, prefix: str, log: EpisodeLog, memory: MemoryStage,
           house: dict[str, Any] | None) -> GoalStage | None:
        """The stage for a GOAT log (its subgoal records and goal images read up front: one
        small topic each), ``None`` for any other log."""
        if not log.is_goat:
            return None
        images = [m.data for m in log.messages([topics.SUBGOAL_IMAGE])]
        objects = {o.id: (o.x, o.y, o.category) for o in HouseSpec.from_dict(house).objects} \
            if house else {}
        return cls(rr, rec, prefix, log.goat_tasks, log.subgoal_records(), images, objects,
                   memory)

    def label(self, k: int) -> str:
        task = self.tasks.get(k)
        kind, text = (task.kind, task.text) if task is not None else ("?", "?")
        return f"subgoal {k} ({kind}): {text}"

    def step(self, b: StepBundle) -> None:
        """After the memory stage: this step's new nodes are known."""
        k = b.record.subgoal
        if k is None:
            return
        k = int(k)
        for mem in b.memory:
            if mem.kind == "node" and mem.node is not None:
                self.node_subgoal.setdefault(int(mem.node.id), k)
        if k != self.current:
            if self.current is not None and self.current not in self.ended:
                self._end(self.current)  # a log without the previous subgoal's record
            self.current = k
            self._start(k, b.step)
        self._retrieved(k, b)
        self.steps.append(b.step)
        self.times.append(b.t_ns)
        self.index.append(float(k))
        record = self.records.get(k)
        if record is not None and b.step >= record.end_step - 1:
            self._end(k)

    def _start(self, k: int, step: int) -> None:
        rr, rec, p = self.rr, self.rec, self.p
        task = self.tasks.get(k)
        rec.log(f"{p}goal/events", rr.TextLog(f"step {step}: {self.label(k)} \u2014 start",
                                              level="INFO"))
        rec.log(f"{p}goal/text", rr.TextDocument(self._document(k), media_type=rr.MediaType.MARKDOWN))
        image = self.images.get(k)
        media = MEDIA_TYPES.get(str(getattr(image, "format", "")).lower())
        if image is not None and media is not None:
            rec.log(f"{p}goal/image", rr.EncodedImage(contents=image.data, media_type=media))
            self.showing_image = True
        elif image is not None:  # a 1.3 goal image: raw rgb8 pixels
            rec.log(f"{p}goal/image", rr.Image(image_pixels(image, rgb=True)))
            self.showing_image = True
        elif self.showing_image:
            rec.log(f"{p}goal/image", rr.Clear(recursive=False))
            self.showing_image = False
        ids = [int(i) for i in (task.object_ids if task else []) if int(i) in self.objects]
        if ids:
            rec.log(f"{p}map/goal", rr.LineStrips2D(
                [ring(*self.objects[i][:2]) for i in ids], radii=0.035, colors=GOAL,
                labels=[f"subgoal {k} goal: {self.objects[i][2]} #{i}" for i in ids],
                show_labels=False, draw_order=15.0))
        else:
            rec.log(f"{p}map/goal", rr.Clear(recursive=False))

    def _document(self, k: int) -> str:
        task = self.tasks.get(k)
        told = (task.instruction or task.category) if task is not None else None
        kind, text = (task.kind, task.text) if task is not None else ("?", "?")
        lines = [f"# Subgoal {k} of {len(self.tasks)}: {kind}", "",
                 f"**{text}**", "", f"the agent is told: {told}"]
        record = self.records.get(k)
        if record is not None:
            geo = record.geodesic_distance
            lines += ["", f"steps {record.start_step}..{record.end_step - 1}"
                      f"; outcome: {outcome_text(record)}"
                      + ("" if geo is None else f"; geodesic distance from its start "
                         f"{float(geo):.2f} m")]
        if k in self.images:
            lines += ["", "the goal image is in the goal image view"]
        return "\n".join(lines)

    def _end(self, k: int) -> None:
        self.ended.add(k)
        record = self.records.get(k)
        if record is None:
            self.rec.log(f"{self.p}goal/events", self.rr.TextLog(
                f"{self.label(k)} \u2014 end: no subgoal record (the log stops here)",
                level="WARN"))
            return
        step = record.end_step - 1
        self.rec.log(f"{self.p}goal/events", self.rr.TextLog(
            f"step {step}: {self.label(k)} \u2014 end: {outcome_text(record)}",
            level="INFO" if record.success else "WARN"))

    def _retrieved(self, k: int, b: StepBundle) -> None:
        ranked = (b.record.retrieval.ranked if b.record.retrieval else None) or []
        seen = self.seen.setdefault(k, set())
        grown: set[int] = set()
        pieces = self.retrieved.setdefault(k, {})
        for r in ranked:
            rid = str(r.id)
            if not rid.startswith("L3:"):
                continue
            i = int(rid[3:])
            if i in seen or i not in self.memory.nodes:
                continue
            seen.add(i)
            piece = (len(seen) - 1) // PIECE
            pieces.setdefault(piece, []).append((i, b.step))
            grown.add(piece)
        for piece in sorted(grown):
            self._piece(k, piece)

    def _piece(self, k: int, piece: int) -> None:
        rr, nodes = self.rr, self.memory.nodes  # the node's caption is on the node itself
        held = self.retrieved[k][piece]
        labels = []
        for i, step in held:
            origin = self.node_subgoal.get(i, k)
            where = "this subgoal" if origin == k else f"subgoal {origin}"
            labels.append(f"subgoal {k}: L3:{i} (recorded in {where}; first retrieved at "
                          f"step {step})")
        self.rec.log(f"{self.p}map/retrieved/subgoal_{k}/{piece:03d}", rr.Points2D(
            [mark_position(*nodes[i][:2], k) for i, _ in held], radii=MARK_RADIUS,
            colors=subgoal_color(k), labels=labels, show_labels=False, draw_order=21.5))

    def finish(self) -> None:
        """The last subgoal's end, the subgoals the budget skipped, the index series."""
        rr, rec, p = self.rr, self.rec, self.p
        if self.current is not None and self.current not in self.ended:
            self._end(self.current)
        for k in sorted(self.records):
            record = self.records[k]
            if k not in self.ended and not record.steps:
                rec.log(f"{p}goal/events", rr.TextLog(
                    f"{self.label(k)} \u2014 skipped: {record.outcome}", level="WARN"))
        if self.steps:
            rec.send_columns(f"{p}goal/index", indexes=[
                rr.TimeColumn("step", sequence=self.steps),
                rr.TimeColumn("sim_time", duration=[t / 1e9 for t in self.times])],
                columns=rr.Scalars.columns(scalars=self.index))
            rec.log(f"{p}goal/index", rr.SeriesLines(
                colors=[(60, 60, 60)], names=["subgoal index"], interpolation_mode="StepAfter"),
                static=True)
