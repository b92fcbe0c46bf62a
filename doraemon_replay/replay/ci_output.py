"""Strict-replay results in the forms CI systems read: JUnit XML and GitHub annotations.

A result is the plain dict ``doraemon replay`` builds per log (``log``,
``ok``, ``steps``, ``matched``, ``text`` with the first-divergence report,
``unreadable`` for a log that could not be replayed, ``seconds`` and
``classname``). The JUnit file has one test case per log: the name is the
log's file name, the classname its house and task (``house3.plant``), the
failure message the first line of the divergence report and its body the
whole report. It is written with the standard library's ElementTree and
validates against the JUnit schema pytest ships (``tests/data/junit-10.xsd``)
that GitLab, Jenkins and GitHub's test reporters read.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from doraemon_replay.log.records import Metadata

SUITE_NAME = "doraemon replay"
# XML 1.0 cannot carry most control characters, not even escaped.
_NOT_XML = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\ud800-\udfff\ufffe\uffff]")


def classname_of(metadata: Mapping[str, Any]) -> str:
    """``house<seed>.<task>`` for a sim log, ``<source>.<task>`` for a robot or live one."""
    meta = Metadata.from_json(metadata)
    task = meta.task_of()
    category = task.category if task else "no-task"
    house, source = meta.seeds_of().house_seed, meta.source
    if source == "sim" and house is not None:
        return f"house{house}.{category}"
    return f"{source}.{category}"


def _xml_text(text: str) -> str:
    return _NOT_XML.sub("?", text)


def _seconds(value: float) -> str:
    return f"{max(value, 0.0):.3f}"  # the schema's SUREFIRE_TIME: digits, at most 3 decimals


def junit_tree(results: Iterable[Mapping[str, Any]], *, suite: str = SUITE_NAME) -> ET.ElementTree:
    rows = list(results)
    failures = sum(1 for r in rows if "unreadable" not in r and not r.get("ok"))
    errors = sum(1 for r in rows if "unreadable" in r)
    total = sum(float(r.get("seconds", 0.0)) for r in rows)
    root = ET.Element("testsuites", {"name": suite, "tests": str(len(rows)),
                                     "failures": str(failures), "errors": str(errors),
                                     "time": _seconds(total)})
    node = ET.SubElement(root, "testsuite", {"name": suite, "tests": str(len(rows)),
                                             "failures": str(failures), "errors": str(errors),
                                             "skipped": "0", "time": _seconds(total)})
    for r in rows:
        case = ET.SubElement(node, "testcase", {
            "name": _xml_text(Path(str(r["log"])).name),
            "classname": _xml_text(str(r.get("classname", "unreadable"))),
            "time": _seconds(float(r.get("seconds", 0.0)))})
        if "unreadable" in r:
            message = str(r["unreadable"])
            err = ET.SubElement(case, "error", {"type": "unreadable log",
                                                "message": _xml_text(message)})
            err.text = _xml_text(message)
        elif not r.get("ok"):
            report = str(r.get("text", ""))
            fail = ET.SubElement(case, "failure", {
                "type": "replay divergence",
                "message": _xml_text(report.splitlines()[0] if report else "diverged")})
            fail.text = _xml_text(f"{r['log']}: diverged after {r.get('matched', 0)} of "
                                  f"{r.get('steps', 0)} compared steps matched\n{report}")
        else:
            out = ET.SubElement(case, "system-out")
            out.text = f"all {r.get('steps', 0)} steps match"
    ET.indent(root)
    return ET.ElementTree(root)


def write_junit(results: Iterable[Mapping[str, Any]], path: str | Path) -> Path:
    path = Path(path)
    with path.open("wb") as fh:
        junit_tree(results).write(fh, encoding="utf-8", xml_declaration=True)
        fh.write(b"\n")
    return path


def _escape_data(text: str) -> str:
    return text.replace("%", "%25").replace("\r", "%0D").replace("\n", "%0A")


def _escape_property(text: str) -> str:
    return _escape_data(text).replace(":", "%3A").replace(",", "%2C")


def github_annotation(result: Mapping[str, Any]) -> str | None:
    """One ``::error file=...,title=...::message`` workflow command, or None for a match."""
    log = str(result["log"])
    if "unreadable" in result:
        title, message = "unreadable log", str(result["unreadable"])
    elif not result.get("ok"):
        first = result.get("first_divergence") or {}
        title = f"replay diverged at step {first.get('step', '?')}"
        message = str(result.get("text", ""))
    else:
        return None
    return f"::error file={_escape_property(log)},title={_escape_property(title)}::" \
        f"{_escape_data(message)}"
