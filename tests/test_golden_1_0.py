"""The frozen format 1.0 goldens keep working: read, evaluate, doctor and what-if; and a log
in the 1.0 encoding replays strictly.

The frozen logs' own strict replay diverges at step 0, as it should: they were recorded by
the agent before the stand-in VLM and the memory prompt's bearing (today's code decides
differently, and replay says where). What the format owes them is that the 1.0 encoding
(depth and segmentation as 16-bit PNG) feeds today's agent the pixels it would get from
1.2: every current golden rewritten in it replays strictly and evaluates the same."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from mcap.reader import make_reader

from doraemon_replay.cli.main import main
from doraemon_replay.log.reader import EpisodeLog
from evaluators.logs import evaluate_log

ROOT = Path(__file__).resolve().parents[1]
FROZEN = sorted((ROOT / "fixtures" / "golden-1.0").glob("*.mcap"))
CURRENT = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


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


@pytest.mark.parametrize("log", CURRENT, ids=lambda p: p.name[:20])
def test_the_1_0_encoding_replays_strictly(log, tmp_path, capsys):
    from bench.log_bench import as_format_1_0  # what the bench's 1.0 byte count writes

    old = tmp_path / f"{log.stem}.format-1.0.mcap"
    as_format_1_0(log, old)
    with EpisodeLog(old) as ep:
        assert ep.metadata["schema_version"] == "1.0"
    with old.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    by_topic = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert by_topic["/camera/depth"] == by_topic["/camera/segmentation"] == \
        "foxglove.CompressedImage"
    assert main(["replay", str(old)]) == 0
    assert "steps match" in capsys.readouterr().out
    assert evaluate_log(old) == evaluate_log(log)
