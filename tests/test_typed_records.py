"""The readers hand out typed records, and no module outside ``doraemon_replay/log/`` picks a
record apart by string key: ``steps()``, ``vlm_records()``, ``episode()``, ``frames()`` and
the step bundles give instances of the record types, read by attribute."""

from __future__ import annotations

import ast
from pathlib import Path

from doraemon_replay.log.bundles import step_bundles
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import (
    EpisodeRecord,
    MemoryRecord,
    StepRecord,
    VlmRecord,
)
from doraemon_replay.log.schema import MEMORY, VLM

ROOT = Path(__file__).resolve().parents[1]
GOLDENS = sorted((ROOT / "fixtures").glob("golden*/*.mcap"))
# The calls that give records, and what each binds: the record itself, or the record first in
# a tuple (``for step, obs in log.frames()``).
RECORD_CALLS = {"steps": 0, "vlm_records": 0, "episode": 0, "episode_record": 0,
                "records": 0, "subgoal_records": 0, "frames": 1, "bundles": 1}
RECORD_ATTRIBUTES = {"record", "decision", "pose", "pose_after", "retrieval", "stuck",
                     "action", "tokens", "node", "tree"}


def test_the_readers_give_instances_of_the_record_types() -> None:
    for path in GOLDENS:
        with EpisodeLog(path) as log:
            steps = list(log.steps())
            assert steps and all(isinstance(s, StepRecord) for s in steps)
            assert all(isinstance(v, VlmRecord) for v in log.vlm_records())
            assert isinstance(log.episode(), EpisodeRecord)
            for step, _ in log.bundles(segmentation=False):
                assert isinstance(step, StepRecord)
            for b in step_bundles(log, [VLM, MEMORY]):
                assert isinstance(b.step, StepRecord)
                assert all(isinstance(v, VlmRecord) for v in b.vlm)
                assert all(isinstance(m, MemoryRecord) for m in b.memory)


def _record_names(tree: ast.AST) -> set[str]:
    """Names bound to what a record call gives, anywhere in the module."""
    names: set[str] = set()

    def call_kind(node: ast.AST) -> int | None:
        while isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.args:
            node = node.args[0]  # list(log.steps()), sorted(...), enumerate(...)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            if node.func.attr == "records" and not node.args:
                return None  # not EpisodeLog.records(kind): a cache's own records()
            return RECORD_CALLS.get(node.func.attr)
        return None

    def bind(target: ast.AST, kind: int) -> None:
        if kind == 0 and isinstance(target, ast.Name):
            names.add(target.id)
        elif kind == 1 and isinstance(target, ast.Tuple) and target.elts and \
                isinstance(target.elts[0], ast.Name):
            names.add(target.elts[0].id)

    for node in ast.walk(tree):
        if isinstance(node, ast.For | ast.comprehension):
            kind = call_kind(node.iter)
            if kind is not None:
                bind(node.target, kind)
        elif isinstance(node, ast.Assign) and len(node.targets) == 1:
            kind = call_kind(node.value)
            if kind == 0 and isinstance(node.value, ast.Call) and isinstance(
                    node.value.func, ast.Attribute) and node.value.func.attr in (
                    "episode", "episode_record"):
                bind(node.targets[0], 0)
    return names


def _is_record(node: ast.AST, names: set[str]) -> bool:
    if isinstance(node, ast.Name):
        return node.id in names
    if isinstance(node, ast.Attribute):
        return node.attr in RECORD_ATTRIBUTES and _is_record_base(node.value, names)
    return False


def _is_record_base(node: ast.AST, names: set[str]) -> bool:
    return _is_record(node, names) or (isinstance(node, ast.Name) and node.id in (
        "b", "bundle", "step", "es", "s"))


def test_no_module_outside_the_log_package_indexes_a_record_by_string_key() -> None:
    found = []
    files = [p for d in ("doraemon_replay", "recorders", "evaluators", "bench")
             for p in sorted((ROOT / d).rglob("*.py"))
             if "doraemon_replay/log/" not in p.as_posix()]
    for path in files:
        module = ast.parse(path.read_text(encoding="utf-8"))
        scopes = [n for n in ast.walk(module)
                  if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
        for scope in scopes:  # a name bound to records in one function is one of them there
            found += _string_keys(path, scope)
    assert not found, "\n".join(sorted(set(found)))


def _string_keys(path: Path, scope: ast.AST) -> list[str]:
    found = []
    names = _record_names(scope)
    for node in ast.walk(scope):
        target = key = None
        if isinstance(node, ast.Subscript):
            target, key = node.value, node.slice
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                node.func.attr == "get" and node.args:
            target, key = node.func.value, node.args[0]
        if target is None or not (isinstance(key, ast.Constant) and isinstance(key.value, str)):
            continue
        if _is_record(target, names):
            found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)[:70]}")
    return found
