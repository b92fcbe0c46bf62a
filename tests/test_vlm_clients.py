"""The real Gemini and OpenAI client libraries against a loopback server."""

from __future__ import annotations

import base64

import numpy as np
import pytest

from doraemon_replay.errors import ServiceError, UsageError
from doraemon_replay.vlm.cache import Budget, BudgetExhausted, CachedVlm
from doraemon_replay.vlm.gemini import GeminiBackend
from doraemon_replay.vlm.openai_compat import OpenAIBackend
from doraemon_replay.vlm.types import GenerationConfig, VlmRequest
from tests.loopback import Reply, ScriptedServer, gemini_ok, openai_ok

IMAGE = (np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3) * 5)


def _request(prompt: str = "find the sofa") -> VlmRequest:
    return VlmRequest(role="exec", model="", prompt=prompt, images=(IMAGE,),
                      generation=GenerationConfig(temperature=0.7, top_p=0.8,
                                                  max_output_tokens=256), step=3)


@pytest.fixture()
def gemini_key(monkeypatch):
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    monkeypatch.setenv("GEMINI_API_KEY", "test-gemini-key-123")
    return "test-gemini-key-123"


@pytest.fixture()
def openai_key(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "test-openai-key-456")
    return "test-openai-key-456"


def _gemini(url: str, **kw) -> GeminiBackend:
    return GeminiBackend("gemini-test", base_url=url, retry_initial_s=0.01, retry_max_s=0.05, **kw)


def test_gemini_sends_prompt_image_model_config_and_key(gemini_key):
    with ScriptedServer([Reply(200, gemini_ok('Going left.\n{"action": 2}'))]) as srv:
        resp = _gemini(srv.url).generate(_request())
    assert resp.text.endswith('{"action": 2}') and resp.source == "live"
    assert (resp.input_tokens, resp.output_tokens) == (11, 7) and resp.latency_ms >= 0
    seen = srv.seen[0]
    assert "models/gemini-test:generateContent" in seen.path
    assert seen.headers["x-goog-api-key"] == gemini_key
    body = seen.json()
    parts = body["contents"][0]["parts"]
    inline = [p for p in parts if "inlineData" in p]
    mime = inline[0]["inlineData"].get("mimeType") or inline[0]["inlineData"].get("mime_type")
    assert len(inline) == 1 and mime == "image/png"
    png = base64.b64decode(inline[0]["inlineData"]["data"])
    assert png.startswith(b"\x89PNG")
    assert [p["text"] for p in parts if "text" in p] == ["find the sofa"]
    gen = body["generationConfig"]
    assert gen["temperature"] == 0.7 and gen["topP"] == 0.8 and gen["maxOutputTokens"] == 256


def test_gemini_retries_429_and_5xx_then_succeeds(gemini_key):
    replies = [Reply(429, {"error": {"code": 429, "message": "slow down", "status": "RESOURCE_EXHAUSTED"}}),
               Reply(503, {"error": {"code": 503, "message": "busy", "status": "UNAVAILABLE"}}),
               Reply(200, gemini_ok('{"action": 1}'))]
    with ScriptedServer(replies) as srv:
        resp = _gemini(srv.url, max_retries=3).generate(_request())
    assert resp.text == '{"action": 1}' and len(srv.seen) == 3


def test_gemini_gives_up_with_one_clear_error(gemini_key):
    boom = {"error": {"code": 500, "message": "boom", "status": "INTERNAL"}}
    with ScriptedServer([Reply(500, boom)]) as srv:
        with pytest.raises(ServiceError) as exc:
            _gemini(srv.url, max_retries=2).generate(_request())
    assert len(srv.seen) == 3 and "500" in str(exc.value) and exc.value.exit_code == 4
    assert gemini_key not in str(exc.value)


def test_gemini_timeout_and_garbage_body(gemini_key):
    with ScriptedServer([Reply(200, gemini_ok("late"), delay_s=1.5)]) as srv:
        with pytest.raises(ServiceError):
            GeminiBackend("g", base_url=srv.url, timeout_s=0.3, max_retries=0).generate(_request())
    with ScriptedServer([Reply(200, b"<html>not json</html>")]) as srv:
        with pytest.raises(ServiceError):
            _gemini(srv.url, max_retries=0).generate(_request())


def test_gemini_needs_a_key(monkeypatch):
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    with pytest.raises(UsageError, match="GEMINI_API_KEY"):
        GeminiBackend("g")


def _openai(url: str, **kw) -> OpenAIBackend:
    return OpenAIBackend("qwen-vl-test", base_url=url + "/v1", **kw)


def test_openai_sends_prompt_image_model_config_and_key(openai_key):
    with ScriptedServer([Reply(200, openai_ok('Thinking.\n{"action": 4}'))]) as srv:
        resp = _openai(srv.url).generate(_request())
    assert resp.text.endswith('{"action": 4}') and (resp.input_tokens, resp.output_tokens) == (13, 5)
    seen = srv.seen[0]
    assert seen.path == "/v1/chat/completions"
    assert seen.headers["authorization"] == f"Bearer {openai_key}"
    body = seen.json()
    assert body["model"] == "qwen-vl-test" and body["temperature"] == 0.7
    assert body["top_p"] == 0.8 and body["max_tokens"] == 256
    content = body["messages"][0]["content"]
    assert content[0] == {"type": "text", "text": "find the sofa"}
    assert content[1]["image_url"]["url"].startswith("data:image/png;base64,")


def test_openai_retries_then_fails_cleanly(openai_key):
    replies = [Reply(429, {"error": {"message": "rate"}}, headers={"retry-after-ms": "5"}),
               Reply(200, openai_ok('{"action": 1}'))]
    with ScriptedServer(replies) as srv:
        assert _openai(srv.url, max_retries=2).generate(_request()).text == '{"action": 1}'
        assert len(srv.seen) == 2
    with ScriptedServer([Reply(500, {"error": {"message": "down"}},
                               headers={"retry-after-ms": "5"})]) as srv:
        with pytest.raises(ServiceError) as exc:
            _openai(srv.url, max_retries=1).generate(_request())
        assert len(srv.seen) == 2 and "500" in str(exc.value)
    assert openai_key not in str(exc.value)


def test_openai_timeout_and_garbage(openai_key):
    with ScriptedServer([Reply(200, openai_ok("late"), delay_s=1.5)]) as srv:
        with pytest.raises(ServiceError):
            _openai(srv.url, timeout_s=0.3, max_retries=0).generate(_request())
    with ScriptedServer([Reply(200, b"garbage{")]) as srv:
        with pytest.raises(ServiceError):
            _openai(srv.url, max_retries=0).generate(_request())


def test_openai_local_endpoint_needs_no_key(monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    with ScriptedServer([Reply(200, openai_ok('{"action": 0}'))]) as srv:
        assert _openai(srv.url).generate(_request()).text == '{"action": 0}'


def test_budget_stops_live_calls(gemini_key):
    with ScriptedServer([Reply(200, gemini_ok('{"action": 1}', 100, 20))]) as srv:
        vlm = CachedVlm(_gemini(srv.url), mode="record", budget=Budget(max_calls=2))
        vlm.generate(_request("a"))
        vlm.generate(_request("b"))
        with pytest.raises(BudgetExhausted, match="2 of 2 calls"):
            vlm.generate(_request("c"))
        assert len(srv.seen) == 2
        vlm.new_episode()  # the budget is per episode
        vlm.generate(_request("c"))
        tokens = CachedVlm(_gemini(srv.url), mode="record", budget=Budget(max_tokens=100))
        tokens.generate(_request("x"))
        with pytest.raises(BudgetExhausted, match="tokens"):
            tokens.generate(_request("y"))
        cost = CachedVlm(_gemini(srv.url), mode="record",
                         budget=Budget(max_cost=0.001, price_in_per_mtok=10.0))
        cost.generate(_request("x"))
        with pytest.raises(BudgetExhausted, match="cost"):
            cost.generate(_request("y"))
    assert BudgetExhausted("x").exit_code == 4
