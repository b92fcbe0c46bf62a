"""The frozen format 1.0 goldens keep working: read, evaluate, doctor and what-if."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.reader import EpisodeLog
from evaluators.logs import evaluate_log

ROOT = Path(__file__).resolve().parents[1]
FROZEN = sorted((ROOT / "fixtures" / "golden-1.0").glob("*.mcap"))


def test_there_are_three_frozen_logs():
    assert len(FROZEN) == 3


@pytest.mark.parametrize("log", FROZEN, ids=lambda p: p.name[:20])
def test_read_and_evaluate(log):
    with EpisodeLog(log) as ep:
        assert ep.metadata["schema_version"] == "1.0"
        assert ep.metadata["vlm"]["backend"] == "oracle"  # recorded before: keeps its label
        frames = list(ep.frames())
        assert frames and all(obs.depth.shape == obs.rgb.shape[:2] for _, obs in frames)
    got = json.loads(json.dumps(evaluate_log(log)))
    want = json.loads(log.with_suffix(".expected.json").read_text())
    for key, value in want.items():
        assert got[key] == value or (isinstance(value, float) and math.isclose(got[key], value)), key


def test_doctor_and_whatif(capsys):
    for log in FROZEN:
        assert main(["doctor", str(log)]) == 0
        assert "healthy" in capsys.readouterr().out
        assert main(["whatif", str(log), "--set", "retrieval.top_k=4"]) == 0
        assert "retrieval top-1" in capsys.readouterr().out
        assert main(["whatif", str(log), "--set", "retrieval.top_k=4", "--vlm", "standin"]) == 0
        assert "answered by standin" in capsys.readouterr().out
