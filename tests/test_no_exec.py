"""No call of the builtins ``exec`` or ``eval`` in the package, the recorders or the
evaluators: the records are checked by their types (msgspec), not by generated source. A
method of that name (torch's ``model.eval()``) is no such call."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_no_builtin_exec_or_eval_in_the_sources() -> None:
    found = []
    files = [p for d in ("doraemon_replay", "recorders", "evaluators")
             for p in sorted((ROOT / d).rglob("*.py"))]
    assert len(files) > 50
    for path in files:
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and \
                    node.func.id in ("exec", "eval", "compile", "__import__"):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.func.id}(...)")
            if isinstance(node, ast.Attribute) and node.attr in ("exec", "eval") and \
                    isinstance(node.value, ast.Name) and node.value.id in ("builtins",
                                                                            "__builtins__"):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno} builtins.{node.attr}")
    assert not found, found
