"""The documentation site: its reference pages come from the code, and the build follows it.

``test_a_changed_flag_help_changes_the_built_cli_page`` copies the project, changes one
flag's help in the copy and builds the copy's site with ``mkdocs build --strict``: the built
CLI page carries the new text. The other tests check the generated pages against the code
they come from, without a build.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
HOOK = ROOT / "docs" / "hooks" / "reference.py"


def _hook() -> Any:
    spec = importlib.util.spec_from_file_location("docs_reference", HOOK)
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_cli_page_holds_every_verbs_help() -> None:
    from doraemon_replay.cli.main import VERBS, build_parser

    page = _hook().cli_page()
    for verb in VERBS:
        assert f"## `doraemon {verb}`" in page, verb
    # Nested verbs too (doraemon cache export, doraemon golden refresh).
    assert "### `doraemon golden refresh`" in page and "### `doraemon cache export`" in page
    os.environ.setdefault("COLUMNS", "100")
    replay = next(a for a in build_parser()._actions if a.dest == "verb").choices["replay"]
    assert "--tolerance ABS" in page and (replay.description or "").splitlines()[0] in page


def test_the_config_page_lists_every_key_with_its_range() -> None:
    from doraemon_replay.config.ranges import RANGES

    page = _hook().config_page()
    rows = {m.group(1) for m in re.finditer(r"^\| `([\w.]+)` \|", page, flags=re.M)}
    assert rows == set(RANGES)
    assert "| `sim.width` | `640` | `640` | [64, 4096] | pixels |" in page


def test_the_log_format_page_lists_every_topic_and_record_field() -> None:
    from doraemon_replay.log.records import RECORD_TYPES
    from doraemon_replay.log.schema import PROTOBUF_TOPICS

    page = _hook().log_format_page()
    for topic in [*PROTOBUF_TOPICS, *RECORD_TYPES]:
        assert f"| `{topic}` |" in page, topic
    from doraemon_replay.log.records import Metadata

    for name in Metadata.SHAPES:
        assert f"| `{name}` |" in page, name
    for kind in RECORD_TYPES.values():
        assert f"## {kind.__name__}" in page
        for field in kind.json_schema().get("properties", {}):
            assert f"| `{field}` |" in page, (kind.__name__, field)


def test_the_exit_code_page_lists_every_code_and_error_class() -> None:
    from doraemon_replay import errors
    from doraemon_replay.cli.main import EXIT_INTERNAL

    hook = _hook()
    page = hook.exit_codes_page()
    codes = {int(c) for c in re.findall(r"^\| (\d+) \| `EXIT_", page, flags=re.M)}
    assert codes == {errors.EXIT_OK, errors.EXIT_CHECK_FAILED, errors.EXIT_USAGE,
                     errors.EXIT_INPUT, errors.EXIT_SERVICE, errors.EXIT_INTERRUPTED, EXIT_INTERNAL}
    for cls in hook._error_classes():
        assert f"| `{cls.__module__}.{cls.__name__}` | {cls.exit_code} |" in page, cls


def test_make_docs_builds_strict_and_ci_runs_it() -> None:
    make = (ROOT / "Makefile").read_text()
    assert re.search(r"^docs: .*\n\t.*mkdocs build --strict", make, flags=re.M)
    assert "make docs" in (ROOT / ".ci" / "run").read_text()
    assert "/site/" in (ROOT / ".gitignore").read_text().splitlines()


def _copy_project(dest: Path) -> None:
    skip = shutil.ignore_patterns("__pycache__", "node_modules", "*.png")
    for name in ("doraemon_replay", "evaluators", "recorders", "docs"):
        shutil.copytree(ROOT / name, dest / name, ignore=skip)
    shutil.copy(ROOT / "mkdocs.yml", dest / "mkdocs.yml")
    # The pages' figures, as empty files: the build checks that they exist, not what they show.
    for png in (ROOT / "docs").rglob("*.png"):
        if "node_modules" not in png.parts:
            (dest / png.relative_to(ROOT)).touch()


def test_a_changed_flag_help_changes_the_built_cli_page(tmp_path: Path) -> None:
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    project = tmp_path / "project"
    _copy_project(project)
    replay = project / "doraemon_replay" / "cli" / "replay.py"
    old = "compare floats within this absolute tolerance (default: exactly)"
    new = "compare floats within this absolute tolerance, changed for the docs test"
    assert old in replay.read_text()
    replay.write_text(replay.read_text().replace(old, new))
    site = tmp_path / "site"
    env = {**os.environ, "PYTHONPATH": str(project), "NO_MKDOCS_2_WARNING": "1"}
    res = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet",
                          "-f", str(project / "mkdocs.yml"), "-d", str(site)],
                         cwd=project, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    built = (site / "reference" / "cli" / "index.html").read_text()
    assert "changed for the docs test" in built and "(default: exactly)" not in built
    assert "changed for the docs test" not in _hook().cli_page()  # the real tree is untouched
    api = (site / "reference" / "api" / "index.html").read_text()
    assert 'id="doraemon_replay.api.evaluate"' in api  # mkdocstrings rendered the API
