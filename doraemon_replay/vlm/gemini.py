"""Gemini through ``google-genai`` (the successor of the end-of-life ``google-generativeai``).

The key comes from ``GEMINI_API_KEY`` or ``GOOGLE_API_KEY``; images travel as
inline PNG parts; timeouts and retries (exponential backoff with jitter on
408/429/5xx and transport errors) use google-genai's own ``HttpOptions``.
"""

from __future__ import annotations

import time

from doraemon_replay.errors import ServiceError, UsageError
from doraemon_replay.runtime.pacing import PACED
from doraemon_replay.vlm.images import png_bytes
from doraemon_replay.vlm.secrets import api_key, environment_secrets, redact
from doraemon_replay.vlm.types import Source, VlmRequest, VlmResponse

DEFAULT_MODEL = "gemini-2.5-pro"
RETRY_STATUS = [408, 429, 500, 502, 503, 504]


class GeminiBackend:
    name = "gemini"
    source: Source = "live"

    def __init__(self, model: str = DEFAULT_MODEL, *, base_url: str | None = None,
                 timeout_s: float = 60.0, max_retries: int = 4, retry_initial_s: float = 1.0,
                 retry_max_s: float = 30.0) -> None:
        try:
            from google import genai
            from google.genai import types
        except ImportError:
            raise UsageError("the Gemini backend needs google-genai: "
                             "pip install 'doraemon-replay[vlm]'") from None
        self._key = api_key("gemini")
        # The key as sent and as set (a raw value may carry a newline the client never sends).
        self._secrets = (self._key, *environment_secrets())
        if not self._key:
            raise UsageError("the Gemini backend needs GEMINI_API_KEY or GOOGLE_API_KEY in the "
                             "environment (keys are never taken from flags)")
        self.model = model or DEFAULT_MODEL
        self._types = types
        self.max_retries = max_retries
        http = types.HttpOptions(
            base_url=base_url, timeout=int(timeout_s * 1000),
            retry_options=types.HttpRetryOptions(
                attempts=max_retries + 1, initial_delay=retry_initial_s, max_delay=retry_max_s,
                exp_base=2.0, jitter=min(1.0, retry_initial_s), http_status_codes=RETRY_STATUS),
            client_args={"event_hooks": PACED},
        )
        self._client = genai.Client(api_key=self._key, http_options=http)

    def generate(self, request: VlmRequest) -> VlmResponse:
        from google.genai import errors

        types = self._types
        parts = [types.Part.from_bytes(data=png_bytes(im), mime_type="image/png")
                 for im in request.images]
        parts.append(types.Part.from_text(text=request.prompt))
        gen = request.generation
        config = types.GenerateContentConfig(temperature=gen.temperature, top_p=gen.top_p,
                                             max_output_tokens=gen.max_output_tokens)
        model = request.model or self.model
        start = time.perf_counter()
        try:
            response = self._client.models.generate_content(
                model=model, contents=[types.Content(role="user", parts=parts)], config=config)
        except errors.APIError as exc:
            raise ServiceError(redact(f"Gemini {model}: HTTP {exc.code} after "
                                      f"{self.max_retries + 1} attempts: {exc.message}",
                                      *self._secrets)) from None
        except Exception as exc:  # transport errors, timeouts, unreadable bodies
            raise ServiceError(redact(f"Gemini {model}: {type(exc).__name__}: {exc} "
                                      f"(after {self.max_retries + 1} attempts)", *self._secrets)) from None
        latency = (time.perf_counter() - start) * 1000.0
        usage = response.usage_metadata
        try:
            text = response.text or ""
        except ValueError:
            text = ""
        return VlmResponse(text=text, source="live", model=model,
                           input_tokens=int(getattr(usage, "prompt_token_count", 0) or 0),
                           output_tokens=int(getattr(usage, "candidates_token_count", 0) or 0),
                           latency_ms=latency)
