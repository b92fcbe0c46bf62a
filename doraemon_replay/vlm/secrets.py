"""API keys: read from the environment only, never written anywhere."""

from __future__ import annotations

import os

KEY_VARIABLES: dict[str, tuple[str, ...]] = {
    "gemini": ("GEMINI_API_KEY", "GOOGLE_API_KEY"),
    "openai": ("OPENAI_API_KEY",),
}


def api_key(backend: str) -> str | None:
    for name in KEY_VARIABLES.get(backend, ()):
        value = os.environ.get(name)
        if value:
            return value
    return None


def redact(text: str, *secrets: str | None) -> str:
    """The text with every secret replaced by ``***`` (belt and braces for error messages)."""
    for secret in secrets:
        if secret and len(secret) >= 4:
            text = text.replace(secret, "***")
    return text
