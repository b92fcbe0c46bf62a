"""The VLM layer: one ``generate(request) -> response`` interface, real backends, the offline
stand-in, the response cache that makes replay deterministic, answer parsing and prompts.

Import the backends you need from their modules; the heavy client libraries
(``google-genai``, ``openai``) are imported only when a backend is built.
"""

from doraemon_replay.vlm.types import ROLES, GenerationConfig, VlmRequest, VlmResponse

__all__ = ["ROLES", "GenerationConfig", "VlmRequest", "VlmResponse"]
