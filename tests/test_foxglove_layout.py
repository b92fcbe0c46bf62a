"""docs/foxglove-layout.json names only topics and fields a freshly recorded log has."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.reader import EpisodeLog

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
SCRIPT_PREFIX = "/studio_script/"


@pytest.fixture(scope="module")
def fresh_log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("foxglove")
    assert main(["record", "--house-seed", "3", "--episodes", "1", "--set", "sim.width=160",
                 "--set", "sim.height=90", "--max-steps", "6", "--out", str(out)]) == 0
    return next(out.glob("*.mcap"))


def _panels(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _panels(node["first"]) + _panels(node["second"])


def _scripts() -> list[tuple[list[str], str, str]]:
    """(inputs, output, source) of each user script."""
    out = []
    for script in LAYOUT["userNodes"].values():
        src = script["sourceCode"]
        inputs = re.findall(r'"(/[^"]+)"', re.search(r"inputs = \[([^\]]*)\]", src).group(1))
        output = re.search(r'output = "([^"]+)"', src).group(1)
        out.append((inputs, output, src))
    return out


def _paths() -> list[str]:
    """Every topic or topic.field path the panels name (script outputs aside)."""
    found: list[str] = []
    for panel_id, cfg in LAYOUT["configById"].items():
        kind = panel_id.split("!")[0]
        if kind == "Image":
            mode = cfg["imageMode"]
            found += [mode["imageTopic"], mode["calibrationTopic"]]
            found += [t for t in mode.get("annotations", {}) if not t.startswith(SCRIPT_PREFIX)]
        elif kind == "3D":
            found += list(cfg["topics"])
        elif kind == "Plot":
            found += [p["value"] for p in cfg["paths"]]
        elif kind == "RawMessages":
            found.append(cfg["topicPath"])
        elif kind == "RosOut":
            found.append(cfg["topicToRender"])
        else:
            raise AssertionError(f"a panel kind the test does not know: {panel_id}")
    return found


def _resolve(value: Any, fields: list[str]) -> bool:
    for f in fields:
        if isinstance(value, dict):
            if f not in value:
                return False
            value = value[f]
        elif hasattr(value, "DESCRIPTOR"):  # a protobuf message
            if f not in value.DESCRIPTOR.fields_by_name:
                return False
            value = getattr(value, f)
        else:
            return False
    return True


def _messages(log: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    with EpisodeLog(log) as lg:
        for m in lg.messages():
            out.setdefault(m.topic, []).append(m.data)
    return out


def test_the_layout_is_well_formed():
    assert set(_panels(LAYOUT["layout"])) == set(LAYOUT["configById"])
    outputs = {o for _, o, _ in _scripts()}
    for cfg in LAYOUT["configById"].values():
        for t in cfg.get("imageMode", {}).get("annotations", {}):
            assert not t.startswith(SCRIPT_PREFIX) or t in outputs, t


def test_every_topic_and_field_the_layout_names_is_in_a_fresh_log(fresh_log):
    messages = _messages(fresh_log)
    paths = _paths()
    assert any("." in p for p in paths)  # field paths are checked, not only topics
    for path in paths:
        topic, *fields = path.split(".")
        assert messages.get(topic), f"{topic} is not in a freshly recorded log"
        if fields:
            assert any(_resolve(m, fields) for m in messages[topic]), path
    for inputs, _, src in _scripts():
        for topic in inputs:
            assert messages.get(topic), f"the user script reads {topic}, not in the log"
        step = messages["/doraemon/step"]
        for field in set(re.findall(r"\bstep\.(\w+)", src)):
            assert all(field in s for s in step), f"step.{field}"
        for field in set(re.findall(r"\bdecision\.(\w+)", src)):
            assert all(field in s["decision"] for s in step), f"decision.{field}"
        arrows = [c for s in step for c in s["decision"]["candidates"] if c.get("endpoint_px")]
        assert arrows
        for field in set(re.findall(r"\bc\.(\w+)", src)):
            assert all(field in c for c in arrows), f"candidate.{field}"
        cal = messages["/camera/calibration"][0]
        for field in set(re.findall(r"\bcal\.(\w+)", src)):
            assert field in cal.DESCRIPTOR.fields_by_name, f"calibration.{field}"
