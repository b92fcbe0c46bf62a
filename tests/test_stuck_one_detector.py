"""One stuck detector: the agent decides by it and eval measures with it, so under the
``authors_code`` preset (windows of memory-node poses, the rolling-mean rule) the agent's
logged flags and eval's are the same step for step, escapes and their restarts included."""

from __future__ import annotations

from doraemon_replay.config import apply_overrides, preset
from doraemon_replay.log.reader import EpisodeLog
from evaluators.logs import evaluate_log
from evaluators.measures import StuckAnalysis

# The authors' code's rule with a shorter window and threshold, so a 40-step episode of a
# small frame escapes twice (house 5, episode 0 gets stuck by a wall).
AUTHORS_SMALL = ["sim.width=160", "sim.height=90", "sim.max_steps=40", "stuck.window=4",
                 "stuck.rolling_windows=2", "stuck.score_threshold=3.0"]


def test_agent_and_eval_flag_the_same_steps_under_authors_code(tmp_path):
    from recorders.sim_record import RecordJob, record_new

    cfg = apply_overrides(preset("authors_code"), AUTHORS_SMALL)
    assert (cfg.stuck.unit, cfg.stuck.rule) == ("memory_nodes", "rolling_mean")
    res = record_new(RecordJob(5, 0, str(tmp_path), cfg.to_dict()))
    with EpisodeLog(res.path) as log:
        steps = list(log.steps())
    escapes = [s.step for s in steps if s.action is not None and s.action.type == "escape"]
    assert len(escapes) >= 2  # the restart after an escape is exercised
    logged = [s.stuck for s in steps]
    got = evaluate_log(res.path, measures=(StuckAnalysis,))["stuck"]
    assert got["flags"] == [bool(s is not None and s.flag) for s in logged]
    assert got["scores"] == [s.score if s is not None else None for s in logged]
    assert got["eta"] == [s.eta if s is not None else None for s in logged]
    assert all(got["flags"][k] for k in escapes)  # each escape is a flagged step
    # The spells eval reports are the agent's: each ends in an escape.
    assert got["spells"] and all(sp["escape"] for sp in got["spells"])
