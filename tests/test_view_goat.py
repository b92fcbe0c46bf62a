"""`doraemon view` of a GOAT log: subgoal boundaries, goal text and image, retrieval per subgoal.

The .rrd is read back with rerun's chunk reader and checked against the log itself.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log import schema as topics
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.subgoals import log_tasks, subgoal_records
from doraemon_replay.viz.blueprint import entities as blueprint_entities
from doraemon_replay.viz.goals import mark_position

ROOT = Path(__file__).resolve().parents[1]
HOUSE = "77"  # a house no other test uses
SMALL = ["--set", "sim.width=160", "--set", "sim.height=90"]


def record_goat(out: Path, subgoals: int, *settings: str) -> Path:
    # No --workers: `record --task goat` runs with one local worker by default.
    assert main(["record", "--task", "goat", "--subgoals", str(subgoals), "--house-seed", HOUSE,
                 "--episodes", "1", "--out", str(out), *SMALL,
                 *[a for s in settings for a in ("--set", s)]]) == 0
    (log,) = out.glob("house77_goat000_*.mcap")
    return log


def rows(rrd: Path) -> dict[str, list[tuple[int | None, dict[str, Any]]]]:
    """Per entity path: (step or None for static, {component column: value}) per logged row."""
    from rerun.chunk import RrdReader

    out: dict[str, list[tuple[int | None, dict[str, Any]]]] = defaultdict(list)
    for chunk in RrdReader(rrd).stream():
        data = chunk.to_record_batch().to_pydict()
        cols = [k for k in data if ":" in k]
        n = len(next(iter(data.values()))) if data else 0
        for r in range(n):
            step = data["step"][r] if "step" in data else None
            out[chunk.entity_path].append((step, {k: data[k][r] for k in cols
                                                  if data[k][r] is not None}))
    for entity in out:
        out[entity].sort(key=lambda row: -1 if row[0] is None else row[0])
    return out


def texts(entity_rows: list[tuple[int | None, dict[str, Any]]], column: str) -> dict[int, list[str]]:
    got: dict[int, list[str]] = defaultdict(list)
    for step, cols in entity_rows:
        if column in cols and step is not None:
            got[step] += list(cols[column])
    return got


def cols_at(entity_rows: list[tuple[int | None, dict[str, Any]]], step: int) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    for at, cols in entity_rows:
        if at == step:
            merged.update(cols)
    return merged


@pytest.fixture(scope="module")
def goat_view(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("goatview")
    # language, category, image, category: the last one clears the goal image
    log = record_goat(tmp / "logs", 4, "goat.max_steps_per_subgoal=6", "goat.max_steps=24")
    rrd = tmp / "goat.rrd"
    assert main(["view", str(log), "--save", str(rrd)]) == 0
    with EpisodeLog(log) as opened:
        tasks = [t.to_json() for t in log_tasks(opened)]
        subs = [s.to_json() for s in subgoal_records(opened)]
        steps = list(opened.steps())
        images = [m.data for m in opened.messages([topics.SUBGOAL_IMAGE])]
        nodes, node_step = {}, {}
        for m in opened.messages([topics.MEMORY]):
            if m.data.get("kind") == "node":
                n = m.data["node"]
                nodes[int(n["id"])] = (float(n["x"]), float(n["y"]))
                node_step[int(n["id"])] = int(m.data["step"])
    return {"log": log, "rrd": rrd, "rows": rows(rrd), "tasks": tasks, "subs": subs,
            "steps": steps, "images": images, "nodes": nodes, "node_step": node_step}


def test_the_subgoal_boundaries_are_on_the_timeline(goat_view):
    subs, got = goat_view["subs"], goat_view["rows"]
    assert [t["kind"] for t in goat_view["tasks"]] == ["language", "category", "image",
                                                        "category"]
    assert [s["index"] for s in subs] == [0, 1, 2, 3]
    events = texts(got["/goal/events"], "TextLog:text")
    for s in subs:
        k, start, end = s["index"], s["start_step"], s["end_step"] - 1
        head = f"subgoal {k} ({s['kind']}): {s['goal']}"
        assert f"step {start}: {head} \u2014 start" in events[start], (k, events)
        verdict = "success" if s["success"] else "failure"
        ends = [e for e in events[end] if e.startswith(f"step {end}: {head} \u2014 end: ")]
        assert ends and ends[0].endswith(f"{verdict} ({s['outcome']}, {s['steps']} steps, "
                                         f"SPL {s['spl']:.2f})"), (k, events[end])
    # The subgoal index per step is a series: its steps are the boundaries.
    index = {step: cols["Scalars:scalars"][0] for step, cols in got["/goal/index"]
             if step is not None and "Scalars:scalars" in cols}
    assert index == {st.step: float(st.subgoal) for st in goat_view["steps"]}


def test_the_goal_text_is_current_for_each_step(goat_view):
    docs = texts(goat_view["rows"]["/goal/text"], "TextDocument:text")
    assert sorted(docs) == [s["start_step"] for s in goat_view["subs"]]
    for task, s in zip(goat_view["tasks"], goat_view["subs"], strict=True):
        (doc,) = docs[s["start_step"]]
        assert f"# Subgoal {s['index']} of 4: {task['kind']}" in doc
        assert f"**{task['text']}**" in doc
        assert f"the agent is told: {task['task']['instruction'] or task['category']}" in doc


def test_the_goal_image_shows_while_its_subgoal_is_active(goat_view):
    subs, got = goat_view["subs"], goat_view["rows"]
    image_subs = [s for s in subs if s["kind"] == "image"]
    assert image_subs and len(goat_view["images"]) == len(image_subs)
    # Format 1.3 goal images are raw rgb8: shown as an Image of the very pixels.
    shown = {step: cols for step, cols in got["/goal/image"]
             if any(c.startswith("Image:buffer") for c in cols)}
    assert sorted(shown) == [s["start_step"] for s in image_subs]
    for s, image in zip(image_subs, goat_view["images"], strict=True):
        cols = shown[s["start_step"]]
        buffer = next(v for c, v in cols.items() if c.startswith("Image:buffer"))
        assert bytes(np.asarray(buffer[0], dtype=np.uint8)) == bytes(image.data)
    # The next, non-image subgoal clears it: only a Clear is logged at its first step.
    after = subs[image_subs[-1]["index"] + 1]
    assert after["kind"] == "category"
    cleared = cols_at(got["/goal/image"], after["start_step"])
    assert cleared and not any(c.startswith(("EncodedImage", "Image:buffer")) for c in cleared), \
        cleared


def test_retrieved_nodes_are_marked_per_subgoal(goat_view):
    subs, got, nodes = goat_view["subs"], goat_view["rows"], goat_view["nodes"]
    node_subgoal = {i: next(p["index"] for p in subs if p["start_step"] <= step < p["end_step"])
                    for i, step in goat_view["node_step"].items()}
    earlier_marks = 0
    for s in subs:
        k = s["index"]
        expected: set[int] = set()
        for st in goat_view["steps"][s["start_step"]:s["end_step"]]:
            for r in (st.retrieval.ranked if st.retrieval else None) or []:
                expected.add(int(r.id[3:]))
        pieces = [e for e in got if e.startswith(f"/map/retrieved/subgoal_{k}/")]
        if not expected:
            assert not pieces
            continue
        assert pieces, k
        last: dict[str, tuple[list[Any], list[str]]] = {}
        for e in pieces:
            cols = [c for _, c in got[e] if "Points2D:positions" in c][-1]
            last[e] = (cols["Points2D:positions"], cols["Points2D:labels"])
        positions = [tuple(round(v, 4) for v in p) for e in last for p in last[e][0]]
        labels = [lab for e in last for lab in last[e][1]]
        assert sorted(positions) == sorted(
            tuple(round(v, 4) for v in mark_position(*nodes[i], k)) for i in expected)
        for lab in labels:
            assert lab.startswith(f"subgoal {k}: L3:")
            i = int(lab.split("L3:")[1].split(" ")[0])
            origin = node_subgoal[i]
            where = "this subgoal" if origin == k else f"subgoal {origin}"
            assert f"(recorded in {where};" in lab, lab
            earlier_marks += origin < k
    # Memory kept across subgoals: a later subgoal retrieved nodes of an earlier one.
    assert earlier_marks > 0
    # The current subgoal's target instance(s) on the map, per subgoal.
    goal = {step: cols["LineStrips2D:labels"] for step, cols in got["/map/goal"]
            if "LineStrips2D:labels" in cols}
    for s in subs:
        assert goal[s["start_step"]] and all(lab.startswith(f"subgoal {s['index']} goal: ")
                                             for lab in goal[s["start_step"]])


def test_every_goat_view_of_the_blueprint_has_data(goat_view):
    logged = list(goat_view["rows"])
    for root in blueprint_entities([""], goat=True):
        assert any(e == root or e.startswith(root + "/") for e in logged), root


def test_skipped_subgoals_are_listed_and_objectnav_logs_have_no_goal_entities(tmp_path):
    log = record_goat(tmp_path / "logs", 3, "goat.max_steps=2")
    rrd = tmp_path / "short.rrd"
    assert main(["view", str(log), "--save", str(rrd)]) == 0
    got = rows(rrd)
    with EpisodeLog(log) as opened:
        skipped = [s.to_json() for s in subgoal_records(opened) if not s.steps]
    assert skipped  # the episode's budget of 2 steps leaves the last subgoal(s) no step
    events = [t for ts in texts(got["/goal/events"], "TextLog:text").values() for t in ts]
    for s in skipped:
        assert f"subgoal {s['index']} ({s['kind']}): {s['goal']} \u2014 skipped: " \
               f"{s['outcome']}" in events
    golden = sorted((ROOT / "fixtures" / "golden-1.0").glob("*.mcap"))[0]
    plain = tmp_path / "plain.rrd"
    assert main(["view", str(golden), "--save", str(plain)]) == 0
    assert not [e for e in rows(plain) if e.startswith(("/goal", "/map/goal", "/map/retrieved"))]


def test_a_goat_log_cut_before_its_last_subgoal_record_still_views(goat_view, tmp_path):
    from tests.log_surgery import load, write

    base = load(goat_view["log"])
    last = max(i for i in range(len(base.messages)) if base.topic(i) == topics.SUBGOAL)
    base.messages = base.messages[:last]  # as a recorder killed in the last subgoal's end
    cut = write(base, tmp_path / "cut.mcap", {})
    rrd = tmp_path / "cut.rrd"
    assert main(["view", str(cut), "--save", str(rrd)]) == 0
    events = [t for ts in texts(rows(rrd)["/goal/events"], "TextLog:text").values() for t in ts]
    k = goat_view["subs"][-1]["index"]
    task = goat_view["tasks"][k]
    assert f"subgoal {k} ({task['kind']}): {task['text']} \u2014 end: no subgoal record " \
           "(the log stops here)" in events
    assert sum("\u2014 end: success" in e or "\u2014 end: failure" in e for e in events) == k
