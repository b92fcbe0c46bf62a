"""OpenAI-compatible chat completions (OpenAI, vLLM, Ollama, llama.cpp server, proxies).

The key comes from ``OPENAI_API_KEY`` when the endpoint needs one; images go
as PNG data URLs; the ``openai`` client retries 408/409/429/5xx and
connection errors with exponential backoff and jitter.
"""

from __future__ import annotations

import time

from doraemon_replay.errors import ServiceError, UsageError
from doraemon_replay.runtime.pacing import PACED
from doraemon_replay.vlm.images import data_url
from doraemon_replay.vlm.secrets import api_key, environment_secrets, redact
from doraemon_replay.vlm.types import Source, VlmRequest, VlmResponse

DEFAULT_MODEL = "gpt-4o"


class OpenAIBackend:
    name = "openai"
    source: Source = "live"

    def __init__(self, model: str = DEFAULT_MODEL, *, base_url: str | None = None,
                 timeout_s: float = 60.0, max_retries: int = 4) -> None:
        try:
            import openai
        except ImportError:
            raise UsageError("the OpenAI-compatible backend needs openai: "
                             "pip install 'doraemon-replay[vlm]'") from None
        self._key = api_key("openai")
        # The key as sent and as set (a raw value may carry a newline the client never sends).
        self._secrets = (self._key, *environment_secrets())
        if not self._key and base_url is None:
            raise UsageError("the OpenAI backend needs OPENAI_API_KEY in the environment, or "
                             "--vlm-base-url for a local endpoint that needs no key")
        self.model = model or DEFAULT_MODEL
        self.max_retries = max_retries
        self._openai = openai
        # Local servers accept any key; the client insists on one, so send a placeholder.
        self._client = openai.OpenAI(api_key=self._key or "no-key", base_url=base_url,
                                     timeout=timeout_s, max_retries=max_retries,
                                     http_client=openai.DefaultHttpxClient(event_hooks=PACED))

    def generate(self, request: VlmRequest) -> VlmResponse:
        content: list[dict[str, object]] = [{"type": "text", "text": request.prompt}]
        content += [{"type": "image_url", "image_url": {"url": data_url(im)}}
                    for im in request.images]
        gen = request.generation
        model = request.model or self.model
        start = time.perf_counter()
        try:
            response = self._client.chat.completions.create(
                model=model, messages=[{"role": "user", "content": content}],
                temperature=gen.temperature, top_p=gen.top_p, max_tokens=gen.max_output_tokens)
        except self._openai.APIStatusError as exc:
            raise ServiceError(redact(f"OpenAI-compatible {model}: HTTP {exc.status_code} after "
                                      f"{self.max_retries + 1} attempts: {exc.message}",
                                      *self._secrets)) from None
        except Exception as exc:  # timeouts, connection errors, unreadable bodies
            raise ServiceError(redact(f"OpenAI-compatible {model}: {type(exc).__name__}: {exc} "
                                      f"(after {self.max_retries + 1} attempts)", *self._secrets)) from None
        latency = (time.perf_counter() - start) * 1000.0
        text = ""
        try:
            if response.choices and response.choices[0].message.content:
                text = str(response.choices[0].message.content)
        except (AttributeError, IndexError, TypeError):
            text = ""
        usage = getattr(response, "usage", None)
        return VlmResponse(text=text, source="live", model=model,
                           input_tokens=int(getattr(usage, "prompt_tokens", 0) or 0),
                           output_tokens=int(getattr(usage, "completion_tokens", 0) or 0),
                           latency_ms=latency)
