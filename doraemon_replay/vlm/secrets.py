"""API keys: read from the environment only, never written anywhere."""

from __future__ import annotations

import json
import os

KEY_VARIABLES: dict[str, tuple[str, ...]] = {
    "gemini": ("GEMINI_API_KEY", "GOOGLE_API_KEY"),
    "openai": ("OPENAI_API_KEY",),
}


def api_key(backend: str) -> str | None:
    """The backend's key, without the surrounding whitespace that a key read from a secret
    file usually carries (a trailing newline): the key the client sends is this one."""
    for name in KEY_VARIABLES.get(backend, ()):
        value = os.environ.get(name, "").strip()
        if value:
            return value
    return None


def environment_secrets() -> list[str]:
    """Every key variable's value as set, for redacting text built far from the clients."""
    return [os.environ[name] for names in KEY_VARIABLES.values() for name in names
            if os.environ.get(name)]


def _forms(secret: str) -> set[str]:
    """The ways a key can show up in a message: as set (whitespace and all), as sent
    (stripped), and each escaped as JSON or ``repr`` would echo it."""
    forms: set[str] = set()
    for value in {secret, secret.strip()}:
        forms |= {value, json.dumps(value)[1:-1], repr(value)[1:-1]}
    return {f for f in forms if len(f.strip()) >= 4}


def redact(text: str, *secrets: str | None) -> str:
    """The text with every form of every secret replaced by ``***`` (belt and braces for
    error messages: a server may echo the key it was sent)."""
    forms: set[str] = set()
    for secret in secrets:
        if secret:
            forms |= _forms(secret)
    for form in sorted(forms, key=len, reverse=True):  # the longest first: no half-redaction
        text = text.replace(form, "***")
    return text
