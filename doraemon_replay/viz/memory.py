"""The memory stage: the topological map's nodes and edges, the area and room hulls, retrieval.

On the 2D map: ``map/memory/nodes/NNN`` and ``map/memory/edges/NNN`` (one
entity per :data:`NODE_PIECE` node ids, rewritten only while it grows),
``map/memory/areas`` and ``map/memory/rooms`` (the hierarchy's hulls, as of
its last rebuild; each room labelled once), ``map/retrieval`` (this step's
ranked nodes, sized by score). Node and retrieval labels stay hidden on the
map: select or hover a point to read its caption or its score breakdown.
"""

from __future__ import annotations

from typing import Any

from doraemon_replay.log.records import Retrieval, Tree
from doraemon_replay.viz.bundles import StepBundle
from doraemon_replay.viz.map import xy

NODE_PIECE = 64
NODE = (250, 200, 30)
RETRIEVED = (0, 200, 120)
LABEL_COLORS = {"bedroom": (90, 120, 220), "bathroom": (80, 200, 220), "kitchen": (230, 180, 60),
                "living_room": (90, 190, 90), "dining_room": (200, 120, 60),
                "office": (150, 150, 150), "hallway": (180, 120, 200), "unknown": (120, 120, 120)}


class MemoryStage:
    def __init__(self, rr: Any, rec: Any, prefix: str) -> None:
        self.rr, self.rec, self.p = rr, rec, prefix
        self.nodes: dict[int, tuple[float, float, str]] = {}
        self.pieces: dict[int, list[int]] = {}
        self.edges: dict[int, list[tuple[int, int]]] = {}
        self.had_retrieval = False

    def step(self, b: StepBundle) -> None:
        changed: set[int] = set()
        for mem in b.memory:
            if mem.kind == "node" and mem.node is not None:
                node = mem.node
                i = int(node.id)
                self.nodes[i] = (float(node.x), float(node.y), str(node.caption or ""))
                piece = i // NODE_PIECE
                self.pieces.setdefault(piece, []).append(i)
                for other in node.neighbors:
                    self.edges.setdefault(piece, []).append((int(other), i))
                changed.add(piece)
            elif mem.kind == "rebuild" and mem.tree is not None:
                self._hulls(mem.tree)
        for piece in sorted(changed):
            self._piece(piece)
        self._retrieval(b.record.retrieval)

    def _piece(self, piece: int) -> None:
        rr, rec, p = self.rr, self.rec, self.p
        ids = self.pieces[piece]
        rec.log(f"{p}map/memory/nodes/{piece:03d}", rr.Points2D(
            [xy(*self.nodes[i][:2]) for i in ids], radii=0.08, colors=NODE,
            labels=[f"L3:{i} {self.nodes[i][2]}" for i in ids], show_labels=False,
            draw_order=20.0))
        edges = [(a, c) for a, c in self.edges.get(piece, []) if a in self.nodes]
        if edges:
            rec.log(f"{p}map/memory/edges/{piece:03d}", rr.LineStrips2D(
                [[xy(*self.nodes[a][:2]), xy(*self.nodes[c][:2])] for a, c in edges],
                radii=0.012, colors=NODE, draw_order=19.0))

    def _hulls(self, tree: Tree) -> None:
        rr, rec, p = self.rr, self.rec, self.p
        for level, entity in ((2, "areas"), (1, "rooms")):
            strips, colors, labels = [], [], []
            for n in tree.nodes:
                if n.level != level:
                    continue
                hull = [xy(x, y) for x, y in n.hull or []]
                if len(hull) >= 3:
                    hull.append(hull[0])
                elif len(hull) == 1:
                    (u, v), = hull
                    hull = [[u - 0.1, v], [u + 0.1, v]]
                elif not hull:
                    continue
                strips.append(hull)
                colors.append(LABEL_COLORS.get(str(n.label), (200, 200, 200)))
                labels.append(f"{n.id} {n.label}" if level == 1 else str(n.id))
            rec.log(f"{p}map/memory/{entity}", rr.LineStrips2D(
                strips, colors=colors, labels=labels, radii=0.05 if level == 1 else 0.025,
                show_labels=level == 1, draw_order=10.0 + level))

    def _retrieval(self, retrieval: Retrieval | None) -> None:
        rr, rec, p = self.rr, self.rec, self.p
        ranked = [r for r in (retrieval.ranked if retrieval else None) or []
                  if r.id.startswith("L3:") and int(r.id[3:]) in self.nodes]
        if not ranked:
            if self.had_retrieval:
                rec.log(f"{p}map/retrieval", rr.Clear(recursive=False))
                self.had_retrieval = False
            return
        self.had_retrieval = True
        rec.log(f"{p}map/retrieval", rr.Points2D(
            [xy(*self.nodes[int(r.id[3:])][:2]) for r in ranked],
            radii=[0.06 + 0.14 * float(r.score) for r in ranked], colors=RETRIEVED,
            labels=[f"#{k + 1} {r.id} score {float(r.score):.2f} = sem {r.sem:.2f}, "
                    f"spa {r.spa:.2f}, key {r.key:.2f}, time {r.time:.2f}"
                    for k, r in enumerate(ranked)], show_labels=False, draw_order=21.0))

    def finish(self) -> None:
        """Nothing to flush: each piece is written as it changes."""
