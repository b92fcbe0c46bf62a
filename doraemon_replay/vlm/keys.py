"""The response-cache key: what makes two VLM requests "the same".

``key = sha256(canonical JSON of {v, model, role, generation, prompt, images, ordinal})``:

- ``generation``: temperature, top_p, max_output_tokens, each formatted with
  ``format(x, ".6g")`` so no float repr can change a key;
- ``prompt``: the exact text (prompts carry rounded numbers);
- ``images``: for each image, the SHA-256 of its *decoded* pixels with dtype
  and shape (not of PNG bytes, which a zlib or OpenCV upgrade can change);
- ``ordinal``: how many identical requests came before this one in the
  episode, so a temperature-1 model asked the same thing twice keeps both
  answers in order.

Canonical JSON sorts keys and uses compact separators, so dict order never
matters. ``v`` is the key version; changing this recipe bumps it.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from doraemon_replay.vlm.types import GenerationConfig, VlmRequest

KEY_VERSION = 1


def image_hash(image: np.ndarray) -> str:
    """SHA-256 of decoded pixels, their dtype and shape."""
    arr = np.ascontiguousarray(image)
    h = hashlib.sha256()
    h.update(f"{arr.dtype.str}|{'x'.join(map(str, arr.shape))}|".encode())
    h.update(memoryview(arr).cast("B"))  # no copy of the pixels
    return h.hexdigest()


class FrameHashes:
    """Each image of a step hashed once, however many of the step's requests carry it.

    An entry is the image object itself (held, so its ``id`` cannot be reused) and the
    step it was hashed at: the same array in a later step (a robot loop refilling its
    buffer) is hashed again. Within a step the agent never writes to its frame.
    """

    def __init__(self, size: int = 8) -> None:
        self.size = size
        self._entries: dict[int, tuple[np.ndarray, int, str]] = {}

    def get(self, image: np.ndarray, step: int | None) -> str:
        if step is None:
            return image_hash(image)
        hit = self._entries.get(id(image))
        if hit is not None and hit[0] is image and hit[1] == step:
            return hit[2]
        digest = image_hash(image)
        self._entries.pop(id(image), None)
        self._entries[id(image)] = (image, step, digest)
        while len(self._entries) > self.size:
            del self._entries[next(iter(self._entries))]
        return digest


FRAME_HASHES = FrameHashes()


def _generation(cfg: GenerationConfig) -> dict[str, str]:
    return {"temperature": format(cfg.temperature, ".6g"), "top_p": format(cfg.top_p, ".6g"),
            "max_output_tokens": str(int(cfg.max_output_tokens))}


def base_payload(request: VlmRequest) -> dict[str, object]:
    """Everything in the key but the ordinal."""
    return {"v": KEY_VERSION, "model": request.model, "role": request.role,
            "generation": _generation(request.generation), "prompt": request.prompt,
            "images": [FRAME_HASHES.get(im, request.step) for im in request.images]}


def canonical(payload: dict[str, object]) -> str:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def key_from_payload(payload: dict[str, object], ordinal: int) -> str:
    return hashlib.sha256(canonical({**payload, "ordinal": int(ordinal)}).encode()).hexdigest()


def request_key(request: VlmRequest, ordinal: int) -> str:
    return key_from_payload(base_payload(request), ordinal)
