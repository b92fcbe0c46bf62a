"""Requests and responses of the VLM layer, and the backend protocol."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

Role = Literal["decompose", "exec", "stop", "caption"]
ROLES: tuple[str, ...] = ("decompose", "exec", "stop", "caption")
Source = Literal["live", "cache", "standin", "oracle"]  # "oracle": logs made before the stand-in


@dataclass(frozen=True, slots=True)
class GenerationConfig:
    temperature: float = 1.0
    top_p: float = 0.8
    max_output_tokens: int = 1024


@dataclass(frozen=True)
class VlmRequest:
    """One question to a VLM.

    ``images`` are decoded pixel arrays (RGB ``uint8``). ``perception`` holds, per
    image, what a detector would see in it (:func:`doraemon_replay.vlm.perception.perceive`;
    ``None`` for an image without segmentation, a robot's): real backends ignore it, the
    stand-in answers from it and the prompt alone. ``cache_key`` is set by the response
    cache before a backend is asked (the stand-in seeds its error draws from it); like
    ``step``, neither enters the key.
    """

    role: Role
    model: str
    prompt: str
    images: tuple[np.ndarray, ...] = ()
    generation: GenerationConfig = field(default_factory=GenerationConfig)
    perception: tuple[dict[str, Any] | None, ...] | None = None
    step: int | None = None
    cache_key: str | None = None

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"unknown VLM role {self.role!r}; expected one of {ROLES}")


@dataclass(frozen=True, slots=True)
class VlmResponse:
    """What came back. ``latency_ms`` is set for live calls only (never compared by replay)."""

    text: str
    source: Source
    model: str
    input_tokens: int = 0
    output_tokens: int = 0
    latency_ms: float | None = None
    key: str | None = None
    injected: tuple[dict[str, str], ...] = ()  # errors the stand-in's error model injected


class VlmBackend(Protocol):
    """Anything that answers requests: the stand-in, Gemini, an OpenAI-compatible endpoint."""

    name: str
    source: Source

    def generate(self, request: VlmRequest) -> VlmResponse: ...
