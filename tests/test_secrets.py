"""An API key never appears in any file the toolkit writes, nor in its error messages."""

from __future__ import annotations

import numpy as np
import pytest

from doraemon_replay.errors import ServiceError
from doraemon_replay.vlm.cache import CachedVlm, ResponseCache
from doraemon_replay.vlm.gemini import GeminiBackend
from doraemon_replay.vlm.openai_compat import OpenAIBackend
from doraemon_replay.vlm.types import VlmRequest
from tests.loopback import Reply, ScriptedServer, gemini_ok, openai_ok

SECRET_G = "sk-gem-SECRET-7f3a9c1e"
SECRET_O = "sk-oai-SECRET-2b8d4e6f"


def test_keys_reach_the_server_but_no_file_or_message(tmp_path, monkeypatch):
    monkeypatch.setenv("GEMINI_API_KEY", SECRET_G)
    monkeypatch.setenv("OPENAI_API_KEY", SECRET_O)
    records = []
    image = np.full((8, 8, 3), 7, np.uint8)
    messages = []
    with ScriptedServer([Reply(200, gemini_ok('{"action": 1}')),
                         Reply(401, {"error": {"code": 401, "message": f"bad key {SECRET_G}",
                                               "status": "UNAUTHENTICATED"}})]) as srv:
        vlm = CachedVlm(GeminiBackend("g", base_url=srv.url, max_retries=0), mode="record",
                        sink=records.append)
        vlm.generate(VlmRequest(role="exec", model="g", prompt="p", images=(image,), step=0))
        with pytest.raises(ServiceError) as exc:
            vlm.generate(VlmRequest(role="exec", model="g", prompt="q", images=(image,), step=1))
        messages.append(str(exc.value))
        assert srv.seen[0].headers["x-goog-api-key"] == SECRET_G
    with ScriptedServer([Reply(200, openai_ok('{"action": 2}'))]) as srv:
        vlm = CachedVlm(OpenAIBackend("o", base_url=srv.url + "/v1"), mode="record",
                        sink=records.append)
        vlm.generate(VlmRequest(role="exec", model="o", prompt="p", images=(image,), step=0))
        assert srv.seen[0].headers["authorization"] == f"Bearer {SECRET_O}"
    ResponseCache(records).save(tmp_path / "cache.vlmcache.jsonl")
    (tmp_path / "errors.txt").write_text("\n".join(messages))
    for path in tmp_path.rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            assert SECRET_G.encode() not in data and SECRET_O.encode() not in data, path
    assert "***" in messages[0]  # the server echoed the key; the message redacts it
