"""An API key never appears in any file the toolkit writes, nor in its error messages."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.errors import ServiceError
from doraemon_replay.vlm.cache import CachedVlm, ResponseCache
from doraemon_replay.vlm.gemini import GeminiBackend
from doraemon_replay.vlm.openai_compat import OpenAIBackend
from doraemon_replay.vlm.secrets import redact
from doraemon_replay.vlm.types import VlmRequest
from tests.loopback import Reply, ScriptedServer, gemini_ok, openai_ok

ROOT = Path(__file__).resolve().parents[1]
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


RAW_KEY = "sk-test-SECRET123"
UNAUTHORIZED = {"error": {"code": 401, "message": f"Incorrect API key provided: {RAW_KEY}",
                          "status": "UNAUTHENTICATED"}}


def _clear_keys(monkeypatch):
    for name in ("GEMINI_API_KEY", "GOOGLE_API_KEY", "OPENAI_API_KEY"):
        monkeypatch.delenv(name, raising=False)


@pytest.mark.parametrize("variable", ["GEMINI_API_KEY", "GOOGLE_API_KEY", "OPENAI_API_KEY"])
@pytest.mark.parametrize("tail", ["\n", "\r\n", " \t", ""], ids=["lf", "crlf", "blanks", "bare"])
def test_a_key_read_with_whitespace_is_sent_stripped_and_redacted_when_echoed(
        monkeypatch, variable, tail):
    """Finding 7 (issue 30): a key from a secret file (a trailing newline) was sent stripped
    by the client, so the server's echo did not match the raw value the redaction knew."""
    _clear_keys(monkeypatch)
    monkeypatch.setenv(variable, f"{tail}{RAW_KEY}{tail}")
    image = np.zeros((4, 4, 3), np.uint8)
    request = VlmRequest(role="exec", model="m", prompt="p", images=(image,), step=0)
    with ScriptedServer([Reply(401, UNAUTHORIZED)]) as srv:
        if variable == "OPENAI_API_KEY":
            backend = OpenAIBackend("m", base_url=srv.url + "/v1", max_retries=0)
        else:
            backend = GeminiBackend("m", base_url=srv.url, max_retries=0)
        with pytest.raises(ServiceError) as exc:
            backend.generate(request)
    sent = srv.seen[0].headers.get("x-goog-api-key") or srv.seen[0].headers["authorization"]
    assert sent.removeprefix("Bearer ") == RAW_KEY  # the key the client sends: stripped
    message = str(exc.value)
    assert "HTTP 401" in message and RAW_KEY not in message and "***" in message, message


def test_redact_knows_every_form_a_key_is_echoed_in():
    raw = f"{RAW_KEY}\r\n"
    for echoed in (RAW_KEY, raw, "sk-test-SECRET123\\r\\n", repr(raw)):
        assert RAW_KEY not in redact(f"key {echoed} refused", raw), echoed
    assert redact("short ab", "ab") == "short ab"  # too short to redact safely


@pytest.mark.parametrize("workers", ["1", "2"])
def test_the_cli_prints_no_form_of_a_key_the_server_echoes(tmp_path, monkeypatch, workers):
    """Finding 7 through the CLI, in this process and in workers (exit 4, the key redacted)."""
    env = {k: v for k, v in os.environ.items() if not k.endswith("_API_KEY")}
    env.update(GEMINI_API_KEY=f"{RAW_KEY}\n", PYTHONPATH=str(ROOT),
               MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    with ScriptedServer([Reply(401, UNAUTHORIZED)]) as srv:
        proc = subprocess.run(
            [sys.executable, "-m", "doraemon_replay.cli.main", "record", "--house-seed", "3",
             "--episodes", "2", "--max-steps", "3", "--workers", workers, "--vlm", "gemini",
             "--vlm-base-url", srv.url, "--out", str(tmp_path / "logs"), "--set",
             "sim.width=160", "--set", "sim.height=90", "--set", "vlm.max_retries=0"],
            capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
        assert srv.seen, proc.stderr
    assert proc.returncode == 4, proc.stderr
    assert RAW_KEY not in proc.stdout + proc.stderr and "***" in proc.stderr, proc.stderr
    for path in tmp_path.rglob("*"):
        if path.is_file():
            assert RAW_KEY.encode() not in path.read_bytes(), path
