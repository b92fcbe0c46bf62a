"""Building a Rerun recording from a log (and, optionally, its replay or what-if).

Entities (timelines ``step`` and ``sim_time``):

- ``camera/rgb`` the frame, with ``camera/rgb/arrows`` (candidate arrows as Rerun
  primitives, the chosen one green) and ``camera/rgb/labels``; ``camera/depth``;
  ``camera/segmentation`` (sim);
- ``world/house/*`` walls and objects from the log's scene spec (targets magenta),
  ``world/camera`` (pinhole), ``world/robot``, ``world/trajectory``,
  ``world/aori_grid`` (the position-AORI visit counts), ``world/memory/nodes`` and
  ``edges``, ``world/memory/areas`` and ``rooms`` (hulls), ``world/retrieval``;
- ``metrics/*`` time series (AORI both variants, eta, rho, stuck score and
  threshold, retrieval top score, stop votes), written in bulk with ``send_columns``;
- ``vlm/<role>`` every prompt and answer with its source and latency;
  ``agent/knowledge_graph``, ``agent/events`` (escapes, fallbacks, flags, errors);
- ``replay/divergence`` and ``whatif/*`` when asked for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from doraemon_replay.errors import UsageError
from doraemon_replay.log import schema as topics
from doraemon_replay.log.reader import EpisodeLog, image_pixels, intrinsics_from
from doraemon_replay.metrics import AoriPaper, AoriPosition, visible_cells
from doraemon_replay.world.parts import house_parts
from doraemon_replay.world.spec import HouseSpec

LABEL_COLORS = {"bedroom": (90, 120, 220), "bathroom": (80, 200, 220), "kitchen": (230, 180, 60),
                "living_room": (90, 190, 90), "dining_room": (200, 120, 60),
                "office": (150, 150, 150), "hallway": (180, 120, 200), "unknown": (120, 120, 120)}


def rerun() -> Any:
    try:
        import rerun as rr
    except ImportError:
        raise UsageError("the viewer needs rerun-sdk: pip install 'doraemon-replay[viz]'") from None
    return rr


def blueprint(prefixes: Sequence[str]) -> Any:
    import rerun.blueprint as rrb

    columns = []
    for p in prefixes:
        columns.append(rrb.Vertical(
            rrb.Spatial2DView(origin=f"{p}camera/rgb", name=f"{p}camera + arrows"),
            rrb.Horizontal(rrb.Spatial2DView(origin=f"{p}camera/depth", name="depth"),
                           rrb.Spatial2DView(origin=f"{p}camera/segmentation",
                                             name="segmentation")),
            rrb.Spatial3DView(origin=f"{p}world", name=f"{p}house (top-down)",
                              eye_controls=rrb.EyeControls3D(position=[5.0, 4.0, 14.0],
                                                             look_target=[5.0, 4.01, 0.0],
                                                             eye_up=[0.0, 1.0, 0.0])),
            row_shares=[3, 2, 4]))
    side = rrb.Vertical(
        rrb.TimeSeriesView(origin="/", contents=[f"{p}metrics/**" for p in prefixes]
                           + ["whatif/**", "replay/**"], name="metrics"),
        rrb.Tabs(*[rrb.TextLogView(origin=f"{p}vlm", name=f"{p}VLM") for p in prefixes],
                 *[rrb.TextLogView(origin=f"{p}agent", name=f"{p}events") for p in prefixes],
                 rrb.TextDocumentView(origin=f"{prefixes[0]}agent/knowledge_graph",
                                      name="knowledge graph"),
                 rrb.TextLogView(origin="replay", name="replay"),
                 rrb.TextLogView(origin="whatif", name="what-if")),
        row_shares=[2, 3])
    return rrb.Blueprint(rrb.Horizontal(*columns, side), collapse_panels=True)


def _static_house(rr: Any, rec: Any, p: str, house: dict[str, Any] | None,
                  goals: set[int]) -> None:
    if not house:
        return
    spec = HouseSpec.from_dict(house)
    walls: dict[str, list[Any]] = {"centers": [], "half_sizes": [], "quaternions": []}
    objs: dict[str, list[Any]] = {"centers": [], "half_sizes": [], "quaternions": [], "colors": [],
                                  "labels": []}
    names = {o.id: f"{o.category}#{o.id}" for o in spec.objects}
    for part in house_parts(spec):
        if part.kind == "floor":
            continue
        q = [0.0, 0.0, math.sin(part.yaw / 2), math.cos(part.yaw / 2)]
        target = walls if part.kind == "wall" else objs
        target["centers"].append([part.x, part.y, part.z])
        target["half_sizes"].append(list(part.half))
        target["quaternions"].append(q)
        if target is objs:
            goal = part.owner in goals
            objs["colors"].append((230, 0, 230) if goal else
                                  tuple(int(255 * c) for c in part.rgba[:3]))
            objs["labels"].append(names.get(part.owner, "") + (" (target)" if goal else ""))
    rec.log(f"{p}world/house/walls", rr.Boxes3D(centers=walls["centers"],
                                               half_sizes=walls["half_sizes"],
                                               quaternions=walls["quaternions"],
                                               colors=(110, 110, 110)), static=True)
    if objs["centers"]:
        rec.log(f"{p}world/house/objects", rr.Boxes3D(
            centers=objs["centers"], half_sizes=objs["half_sizes"],
            quaternions=objs["quaternions"], colors=objs["colors"], labels=objs["labels"],
            show_labels=False, fill_mode="solid"), static=True)


def _hulls(rr: Any, rec: Any, p: str, tree: dict[str, Any]) -> None:
    for level, entity in ((2, "areas"), (1, "rooms")):
        strips, colors, labels = [], [], []
        for n in tree["nodes"]:
            if n["level"] != level:
                continue
            hull = [[x, y, 0.05 * level] for x, y in n["hull"]]
            if len(hull) >= 3:
                hull.append(hull[0])
            elif len(hull) == 1:
                x, y, z = hull[0]
                hull = [[x - 0.1, y, z], [x + 0.1, y, z]]
            strips.append(hull)
            colors.append(LABEL_COLORS.get(n["label"], (200, 200, 200)))
            labels.append(f"{n['id']} {n['label']}")
        rec.log(f"{p}world/memory/{entity}", rr.LineStrips3D(strips, colors=colors, labels=labels,
                                                            radii=0.02 * (3 - level)))


def log_episode(rec: Any, path: Path, *, prefix: str = "", marks: dict[int, str] | None = None,
                whatif: list[dict[str, Any]] | None = None) -> int:
    """Log one episode under ``prefix``; returns the number of steps."""
    rr = rerun()
    p = prefix
    with EpisodeLog(path) as log:
        meta = log.metadata
        ep = meta.get("episode") if isinstance(meta.get("episode"), dict) else {}
        goals = set(ep.get("goal_ids", [])) if ep else set()
        _static_house(rr, rec, p, meta.get("house") if isinstance(meta.get("house"), dict)
                      else None, goals)
        rec.log(f"{p}agent/source", rr.TextDocument(
            f"log {path.name}\nsource {log.source}\nvlm {meta.get('vlm')}\n"
            f"embedder {meta.get('embedder')}\nconfig {meta.get('config_hash')}"), static=True)
        cfg = meta.get("config") if isinstance(meta.get("config"), dict) else {}
        stuck_threshold = float((cfg.get("stuck") or {}).get("score_threshold", 6.0))
        aori_pos, aori_pap = AoriPosition(), AoriPaper()
        series: dict[str, list[float]] = {k: [] for k in (
            "aori_position", "aori_paper", "eta", "rho", "stuck_score", "stuck_threshold",
            "retrieval_top", "stop_vote")}
        steps_idx: list[int] = []
        times: list[int] = []
        trajectory: list[list[float]] = []
        nodes: dict[int, tuple[float, float]] = {}
        edges: set[tuple[int, int]] = set()
        images: dict[str, Any] = {}
        pending_vlm: list[dict[str, Any]] = []
        pending_mem: list[dict[str, Any]] = []
        n = 0
        for m in log.messages():
            if m.topic in (topics.RGB, topics.DEPTH, topics.SEGMENTATION, topics.CALIBRATION):
                images[m.topic] = m.data
                continue
            if m.topic == topics.VLM:
                pending_vlm.append(m.data)
                continue
            if m.topic == topics.MEMORY:
                pending_mem.append(m.data)
                continue
            if m.topic != topics.STEP:
                continue
            s = m.data
            k = int(s["step"])
            rec.set_time("step", sequence=k)
            rec.set_time("sim_time", duration=int(s["t_ns"]) / 1e9)
            n += 1
            _frame(rr, rec, p, s, images)
            pose = s["pose"]
            trajectory.append([float(pose["x"]), float(pose["y"]), 0.02])
            after = s.get("pose_after") or pose
            rec.log(f"{p}world/robot", rr.Points3D([[after["x"], after["y"], 0.1]], radii=0.17,
                                                   colors=(30, 90, 230)))
            rec.log(f"{p}world/trajectory", rr.LineStrips3D(
                [[*trajectory, [float(after["x"]), float(after["y"]), 0.02]]], radii=0.03,
                colors=(30, 90, 230)))
            aori_pos.update(float(after["x"]), float(after["y"]))
            cells = np.array(list(aori_pos._counts.keys()), dtype=np.float64)
            counts = np.array(list(aori_pos._counts.values()), dtype=np.float64)
            g = aori_pos.grid
            rec.log(f"{p}world/aori_grid", rr.Boxes3D(
                centers=np.column_stack([(cells + 0.5) * g, np.zeros(len(cells))]),
                half_sizes=[[g / 2, g / 2, 0.005]] * len(cells),
                colors=[(255, max(0, 200 - int(40 * c)), 0, 90) for c in counts],
                fill_mode="solid"))
            for mem in pending_mem:
                if mem["kind"] == "node":
                    node = mem["node"]
                    nodes[int(node["id"])] = (float(node["x"]), float(node["y"]))
                    for other in node.get("neighbors", []):
                        edges.add((min(other, node["id"]), max(other, node["id"])))
                elif mem["kind"] == "rebuild":
                    _hulls(rr, rec, p, mem["tree"])
            if nodes:
                ids = sorted(nodes)
                rec.log(f"{p}world/memory/nodes", rr.Points3D(
                    [[nodes[i][0], nodes[i][1], 0.3] for i in ids], radii=0.08,
                    colors=(250, 200, 30), labels=[f"L3:{i}" for i in ids], show_labels=False))
                rec.log(f"{p}world/memory/edges", rr.LineStrips3D(
                    [[[*nodes[a], 0.3], [*nodes[b], 0.3]] for a, b in sorted(edges)
                     if a in nodes and b in nodes], radii=0.01, colors=(250, 200, 30)))
            retrieval = s.get("retrieval")
            if retrieval and retrieval.get("ranked"):
                ranked = [r for r in retrieval["ranked"] if int(r["id"][3:]) in nodes]
                rec.log(f"{p}world/retrieval", rr.Points3D(
                    [[*nodes[int(r["id"][3:])], 0.5] for r in ranked],
                    radii=[0.05 + 0.15 * float(r["score"]) for r in ranked],
                    colors=(0, 200, 120),
                    labels=[f"{r['id']} {r['score']:.2f} (sem {r['sem']:.2f} spa {r['spa']:.2f} "
                            f"key {r['key']:.2f} time {r['time']:.2f})" for r in ranked]))
            for v in pending_vlm:
                latency = f", {v['latency_ms']:.0f} ms" if v.get("latency_ms") is not None else ""
                rec.log(f"{p}vlm/{v['role']}", rr.TextLog(
                    f"[{v['source']}{latency}] {v['role']} key {str(v['key'])[:12]}\n"
                    f"PROMPT:\n{v['prompt']}\nANSWER:\n{v['answer']}", level="INFO"))
            decision = s.get("decision") or {}
            if decision.get("graph"):
                g_ = decision["graph"]
                rec.log(f"{p}agent/knowledge_graph", rr.TextDocument(
                    "\n".join(f"{key}: {val}" for key, val in g_.items())))
            for event in _events(s, decision):
                rec.log(f"{p}agent/events", rr.TextLog(event[1], level=event[0]))
            if marks and k in marks:
                rec.log("replay/divergence", rr.TextLog(marks[k], level="WARN"))
            if whatif is not None and k < len(whatif):
                w = whatif[k]
                ws = (w.get("stuck") or {}).get("score")
                rec.log("whatif/stuck_score", rr.Scalars(float("nan") if ws is None else ws))
                if w.get("escape"):
                    rec.log("whatif/events", rr.TextLog(f"what-if escape: {w['escape']}",
                                                        level="WARN"))
            stuck = s.get("stuck") or {}
            steps_idx.append(k)
            times.append(int(s["t_ns"]))
            series["aori_position"].append(_last(aori_pos))
            series["aori_paper"].append(_paper(aori_pap, s, images))
            series["eta"].append(_num(stuck.get("eta")))
            series["rho"].append(_num(stuck.get("rho")))
            series["stuck_score"].append(_num(stuck.get("score")))
            series["stuck_threshold"].append(stuck_threshold)
            series["retrieval_top"].append(_num((retrieval or {}).get("best")))
            series["stop_vote"].append(_num(decision.get("stop_vote")))
            images, pending_vlm, pending_mem = {}, [], []
        if steps_idx:
            idx = [rr.TimeColumn("step", sequence=steps_idx),
                   rr.TimeColumn("sim_time", duration=[t / 1e9 for t in times])]
            for name, values in series.items():
                rec.send_columns(f"{p}metrics/{name}", indexes=idx,
                                 columns=rr.Scalars.columns(scalars=values))
            if marks:
                rec.send_columns("replay/diverged", indexes=idx, columns=rr.Scalars.columns(
                    scalars=[1.0 if k in marks else 0.0 for k in steps_idx]))
    return n


def _last(acc: AoriPosition) -> float:
    from doraemon_replay.metrics import aori

    return aori(acc.r_overlap, acc.d_norm, w_c=acc.w_c, w_d=acc.w_d)


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _paper(acc: AoriPaper, step: dict[str, Any], images: dict[str, Any]) -> float:
    cam = step.get("camera_pose")
    if topics.DEPTH not in images or topics.CALIBRATION not in images or cam is None:
        return float("nan")
    depth = image_pixels(images[topics.DEPTH]).astype(np.float32) / 1000.0
    k = intrinsics_from(images[topics.CALIBRATION]).matrix()
    cells = visible_cells(depth, k, np.asarray(cam, np.float64).reshape(4, 4), grid=acc.grid)
    return acc.update(cells)


def _events(step: dict[str, Any], decision: dict[str, Any]) -> list[tuple[str, str]]:
    out = []
    if decision.get("escape"):
        e = decision["escape"]
        out.append(("WARN", f"step {step['step']}: stuck -> escape {e['kind']} {e['action']}"))
    if decision.get("fallback"):
        out.append(("WARN", f"step {step['step']}: VLM answer unusable ({decision['fallback']['reason']})"
                    f", fallback to arrow {decision['fallback']['chosen']}"))
    for flag in decision.get("flags") or []:
        out.append(("DEBUG", f"step {step['step']}: {flag}"))
    if decision.get("precision", {}).get("trigger") and decision["precision"].get("step") == step["step"]:
        out.append(("INFO", f"step {step['step']}: precision mode on "
                    f"({decision['precision']['trigger']})"))
    if (step.get("action") or {}).get("type") == "stop":
        out.append(("INFO", f"step {step['step']}: stop ({decision.get('stop_reason')})"))
    return out


def _frame(rr: Any, rec: Any, p: str, step: dict[str, Any], images: dict[str, Any]) -> None:
    if topics.RGB in images:
        rec.log(f"{p}camera/rgb", rr.EncodedImage(contents=images[topics.RGB].data,
                                                  media_type="image/png"))
    cal = images.get(topics.CALIBRATION)
    if cal is not None:
        w, h = int(cal.width), int(cal.height)
        cands = [c for c in step.get("candidates") or [] if c.get("endpoint_px")]
        chosen = step.get("chosen")
        if cands:
            origin = [w / 2, h - 1]
            rec.log(f"{p}camera/rgb/arrows", rr.Arrows2D(
                origins=[origin] * len(cands),
                vectors=[[c["endpoint_px"][0] - origin[0], c["endpoint_px"][1] - origin[1]]
                         for c in cands],
                colors=[(40, 220, 60) if c["id"] == chosen else (230, 40, 40) for c in cands],
                radii=[2.5 if c["id"] == chosen else 1.2 for c in cands],
                labels=[str(c["id"]) for c in cands]))
        else:
            rec.log(f"{p}camera/rgb/arrows", rr.Clear(recursive=False))
        label = "0 turn around" + (" (chosen)" if chosen == 0 else "")
        rec.log(f"{p}camera/rgb/labels", rr.Points2D([[12, h - 12]], radii=6, labels=[label],
                                                    colors=(255, 255, 255)))
        k = list(cal.K)
        cam = step.get("camera_pose")
        if cam is not None:
            t = np.asarray(cam, np.float64).reshape(4, 4)
            rec.log(f"{p}world/camera", rr.Transform3D(translation=t[:3, 3], mat3x3=t[:3, :3]))
            rec.log(f"{p}world/camera", rr.Pinhole(
                image_from_camera=[[k[0], 0, k[2]], [0, k[4], k[5]], [0, 0, 1]], resolution=[w, h],
                camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.6))
    if topics.DEPTH in images:
        rec.log(f"{p}camera/depth", rr.DepthImage(image_pixels(images[topics.DEPTH]),
                                                  meter=1000.0))
    if topics.SEGMENTATION in images:
        rec.log(f"{p}camera/segmentation", rr.SegmentationImage(
            image_pixels(images[topics.SEGMENTATION])))


def build(logs: Sequence[Path], *, save: Path | None, spawn: bool,
          marks: dict[str, dict[int, str]] | None = None,
          whatif: dict[str, list[dict[str, Any]]] | None = None,
          compare: bool = False) -> list[Path]:
    """One recording per log (or one side-by-side recording with ``compare``)."""
    rr = rerun()
    written = []
    groups = [list(logs)] if compare else [[p] for p in logs]
    for g, group in enumerate(groups):
        prefixes = [f"{chr(65 + i)}/" for i in range(len(group))] if compare else [""]
        rec = rr.RecordingStream("doraemon-replay", recording_id=group[0].stem)
        bp = blueprint(prefixes)
        target = None
        if save is not None:
            target = save if len(groups) == 1 else save.with_name(f"{save.stem}_{g}{save.suffix}")
            rec.save(str(target), default_blueprint=bp)
        elif spawn:
            rec.spawn(default_blueprint=bp)
        for path, prefix in zip(group, prefixes, strict=True):
            log_episode(rec, path, prefix=prefix, marks=(marks or {}).get(str(path)),
                        whatif=(whatif or {}).get(str(path)))
        rec.flush()
        rec.disconnect()
        if target is not None:
            written.append(target)
    return written
