"""The import contracts in pyproject.toml (`lint-imports`, part of `make lint`) hold, and break.

Each check copies the three packages and pyproject.toml to a temporary folder, adds one
forbidden import to a module there and runs import-linter on the copy: the untouched copy
passes, every doctored one fails naming the contract it breaks.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("importlinter")

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("doraemon_replay", "evaluators", "recorders")
LINT = "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"


def _copy(tmp_path: Path) -> Path:
    dest = tmp_path / "project"
    dest.mkdir()
    for name in PACKAGES:
        shutil.copytree(ROOT / name, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    return dest


def _lint(project: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", LINT, "--no-cache", "--no-logo"], cwd=project,
                          env={"PYTHONPATH": str(project), "PATH": "/usr/bin:/bin"},
                          capture_output=True, text=True, timeout=120)


def _add_import(project: Path, module: str, line: str) -> None:
    path = project / module
    text = path.read_text()
    # After the module docstring and `from __future__`, where an import belongs.
    anchor = "from __future__ import annotations\n"
    assert anchor in text, module
    path.write_text(text.replace(anchor, anchor + line + "\n", 1))


def test_untouched_copy_keeps_every_contract(tmp_path: Path) -> None:
    res = _lint(_copy(tmp_path))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "0 broken" in res.stdout
    kept = [row for row in res.stdout.splitlines() if row.endswith(" KEPT")]
    for name in ("Layers follow the data flow", "The agent is pure logic", "The log format knows",
                 "Evaluators read logs", "The viewer reads logs", "The world layer is pure"):
        assert any(row.startswith(name) for row in kept), res.stdout


@pytest.mark.parametrize(("module", "line", "contract"), [
    ("doraemon_replay/agent/memory.py", "import doraemon_replay.sim", "The agent is pure logic"),
    ("doraemon_replay/agent/core.py", "from doraemon_replay.world import spec", "The agent is pure logic"),
    ("doraemon_replay/agent/retrieval.py", "import doraemon_replay.log.reader", "The agent is pure logic"),
    ("doraemon_replay/log/writer.py", "import doraemon_replay.agent.core", "The log format knows"),
    ("evaluators/measures.py", "import doraemon_replay.replay.strict", "Evaluators read logs"),
    ("evaluators/table.py", "import doraemon_replay.sim.env", "Evaluators read logs"),
    ("doraemon_replay/viz/text.py", "import doraemon_replay.agent", "The viewer reads logs"),
    ("doraemon_replay/world/geometry.py", "import mujoco", "The world layer is pure"),
    ("doraemon_replay/log/reader.py", "import doraemon_replay.replay.compare", "Layers follow the data flow"),
    ("evaluators/measures.py", "import doraemon_replay.viz.series", "Layers follow the data flow"),
])
def test_a_forbidden_import_breaks_its_contract(tmp_path: Path, module: str, line: str,
                                                contract: str) -> None:
    project = _copy(tmp_path)
    _add_import(project, module, line)
    res = _lint(project)
    assert res.returncode != 0, res.stdout
    broken = [row for row in res.stdout.splitlines() if row.endswith("BROKEN")]
    assert any(row.startswith(contract) for row in broken), res.stdout


def test_the_layer_contract_places_every_subpackage_and_no_module_is_loose():
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    flow = next(c for c in config["contracts"] if c["id"] == "data-flow")
    placed = {name.strip() for layer in flow["layers"] for name in layer.split("|")}
    package = ROOT / "doraemon_replay"
    subpackages = {f"doraemon_replay.{p.name}" for p in package.iterdir()
                   if (p / "__init__.py").is_file()}
    assert subpackages - placed == set(), "add these subpackages to the data-flow layers"
    assert {"recorders", "evaluators"} <= placed
    # The package root holds only what every layer shares: the API, the errors, the types.
    loose = {p.name for p in package.glob("*.py")}
    assert loose == {"__init__.py", "api.py", "errors.py", "types.py"}, loose
