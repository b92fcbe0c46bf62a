"""A log replays, evaluates and re-records the same under other CPUs' kernels (issue: portable).

The goldens and six fresh recordings (three houses no other test records, two episodes each,
320x180) replay strictly and give the identical ``eval --json`` under each forced kernel of
``tests/portability_check.py``; ``golden refresh`` of the fresh recordings stages
byte-identical logs under the default kernels and under two other CPUs' kernels.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.portability_check import GOLDEN, SETTINGS, check, cli, evaluate, record_fresh

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return record_fresh(tmp_path_factory.mktemp("portability") / "fresh")


@pytest.fixture(scope="module")
def baseline(fresh: list[Path]) -> str:
    return evaluate([*GOLDEN, *fresh])


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_every_log_replays_strictly_and_evaluates_the_same_under(
        setting: str, fresh: list[Path], baseline: str) -> None:
    assert check([*GOLDEN, *fresh], SETTINGS[setting], baseline) == []


@pytest.mark.parametrize("kernels", [
    {},
    {"OPENBLAS_CORETYPE": "Sandybridge", "ATEN_CPU_CAPABILITY": "default"},
    {"OPENBLAS_CORETYPE": "Nehalem"},
], ids=["default", "Sandybridge+aten-default", "Nehalem"])
def test_golden_refresh_of_unchanged_logs_stages_the_same_bytes(
        kernels: dict[str, str], fresh: list[Path], tmp_path: Path) -> None:
    golden = tmp_path / "golden"
    golden.mkdir()
    for log in fresh:
        shutil.copy2(log, golden / log.name)
    res = cli(["golden", "refresh", str(golden), "--staging", str(tmp_path / "staged")], kernels)
    assert res.returncode == 0, res.stderr[-2000:]
    for log in fresh:
        staged = tmp_path / "staged" / log.name
        assert staged.read_bytes() == log.read_bytes(), f"{log.name} re-recorded differently"
