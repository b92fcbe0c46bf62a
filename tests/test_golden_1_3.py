"""The frozen format 1.3 golden keeps working: read, evaluate, doctor, what-if and strict replay.

Format 1.3 wrote the decision's summary twice per step (beside ``decision`` and in it); 1.4
writes it once. The 1.3 log's steps read as the same ``StepRecord`` a 1.4 log gives, with the
same values, and this one was recorded by today's agent, so it still replays strictly.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec

from doraemon_replay.cli.main import main
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.records import StepRecord
from doraemon_replay.replay.strict import replay_log
from evaluators.logs import evaluate_log

ROOT = Path(__file__).resolve().parents[1]
(FROZEN,) = sorted((ROOT / "fixtures" / "golden-1.3").glob("*.mcap"))
SUMMARY = ("action", "candidates", "chosen", "stop_votes", "stuck", "retrieval")


def test_the_frozen_1_3_log_reads_its_steps_own_summary_the_same_as_the_decisions() -> None:
    with EpisodeLog(FROZEN) as log:
        assert log.metadata["schema_version"] == "1.3"
        steps = list(log.steps())
    assert steps and all(isinstance(s, StepRecord) and s.decision is not None for s in steps)
    for s in steps:
        d = s.decision
        assert d is not None
        # the keys as 1.3 wrote them, kept (written back unchanged) ...
        assert s.own_action is not msgspec.UNSET and s.own_chosen is not msgspec.UNSET
        # ... and the very values the decision holds, as a 1.4 step reads them off it
        for name in SUMMARY:
            own, of_decision = getattr(s, name), getattr(d, name)
            if name == "stuck" and own is not None:
                assert own.escape == (d.escape.kind if d.escape else None)
                own = msgspec.structs.replace(own, escape=msgspec.UNSET)
            assert own == of_decision, (s.step, name)
        assert s.precision_mode == (bool(d.precision.active) if d.precision else False)


def test_the_frozen_1_3_log_evaluates_to_its_expected_numbers() -> None:
    got = json.loads(json.dumps(evaluate_log(FROZEN)))
    want = json.loads(FROZEN.with_suffix(".expected.json").read_text())
    assert want
    for key, value in want.items():
        assert got[key] == value or (isinstance(value, float) and math.isclose(got[key], value)), key


def test_the_frozen_1_3_log_doctors_whatifs_and_replays_strictly(capsys) -> None:
    assert main(["doctor", str(FROZEN)]) == 0
    assert "healthy" in capsys.readouterr().out
    assert main(["whatif", str(FROZEN), "--set", "retrieval.top_k=4"]) == 0
    assert "retrieval top-1" in capsys.readouterr().out
    assert replay_log(FROZEN).first is None
