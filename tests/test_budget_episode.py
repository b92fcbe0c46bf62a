"""A spent VLM budget stops an episode cleanly, end to end, with a live client on loopback."""

from __future__ import annotations

from doraemon_replay.agent.core import Agent
from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.sim.env import NavEnv
from doraemon_replay.vlm.cache import Budget, CachedVlm
from doraemon_replay.vlm.gemini import GeminiBackend
from doraemon_replay.world.generator import generate_house
from recorders.mcap_recorder import McapRecorder
from recorders.runner import run_episode
from tests.loopback import Reply, ScriptedServer, gemini_ok


def test_budget_spent_mid_episode_ends_it_with_a_reason(tmp_path, monkeypatch):
    monkeypatch.setenv("GEMINI_API_KEY", "loopback-key")
    config = apply_overrides(Config(), ["sim.width=160", "sim.height=90",
                                        "ablation.dorsal_stream=false"])
    env = NavEnv(generate_house(3), config)
    # Every answer: no stop, arrow 1 (the parser takes "done" and "action" from the same JSON).
    with ScriptedServer([Reply(200, gemini_ok('Going on.\n{"done": 0, "action": 1}'))]) as srv:
        backend = GeminiBackend("gemini-test", base_url=srv.url, max_retries=0)
        recorder = McapRecorder(tmp_path, config=config, house=env.house, vlm_backend="gemini",
                                vlm_model="gemini-test", embedder="none")
        vlm = CachedVlm(backend, mode="record", sink=recorder.vlm_sink,
                        budget=Budget(max_calls=7))
        agent = Agent(config, vlm, None, model="gemini-test")
        result = run_episode(env, agent, 0, observers=[recorder])
    env.close()
    assert result.stop_reason == "vlm_budget"
    assert len(srv.seen) == 7  # decompose, then stop + exec per step: 3 whole steps
    assert result.steps == 3 and not result.success
    from doraemon_replay.log.reader import EpisodeLog

    with EpisodeLog(recorder.path or next(tmp_path.glob("*.mcap"))) as log:
        assert log.episode().stop_reason == "vlm_budget"
        assert sum(1 for _ in log.vlm_records()) == 7
