"""Building a backend from the CLI's ``--vlm``, ``--vlm-model`` and ``--vlm-base-url``."""

from __future__ import annotations

from doraemon_replay.config import VlmConfig
from doraemon_replay.errors import UsageError
from doraemon_replay.vlm.types import VlmBackend

BACKENDS: tuple[str, ...] = ("standin", "gemini", "openai")
OLD_NAMES: dict[str, str] = {"oracle": "standin"}  # accepted, with a notice (cli.common)


def make_backend(name: str, config: VlmConfig, *, model: str | None = None,
                 base_url: str | None = None) -> VlmBackend:
    name = OLD_NAMES.get(name, name)
    if name == "standin":
        from doraemon_replay.vlm.standin import StandinVlm

        return StandinVlm(config)
    if name == "gemini":
        from doraemon_replay.vlm.gemini import DEFAULT_MODEL, GeminiBackend

        return GeminiBackend(model or config.model or DEFAULT_MODEL, base_url=base_url,
                             timeout_s=config.timeout_s, max_retries=config.max_retries,
                             retry_initial_s=config.retry_initial_s)
    if name == "openai":
        from doraemon_replay.vlm.openai_compat import DEFAULT_MODEL, OpenAIBackend

        return OpenAIBackend(model or config.model or DEFAULT_MODEL, base_url=base_url,
                             timeout_s=config.timeout_s, max_retries=config.max_retries)
    raise UsageError(f"unknown VLM backend {name!r}; choose one of {', '.join(BACKENDS)}")
