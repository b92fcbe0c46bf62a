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
from collections.abc import Mapping
from typing import Any, TypedDict

import numpy as np

from doraemon_replay.numeric import compiled
from doraemon_replay.vlm.types import GenerationConfig, VlmRequest

KEY_VERSION = 1


def image_hash(image: np.ndarray) -> str:
    """SHA-256 of decoded pixels, their dtype and shape."""
    arr = np.ascontiguousarray(image)
    h = hashlib.sha256()
    h.update(_header(arr))
    h.update(arr.data.cast("B"))  # no copy of the pixels
    return h.hexdigest()


def _header(arr: np.ndarray) -> bytes:
    return f"{arr.dtype.str}|{'x'.join(map(str, arr.shape))}|".encode()


BLOCK_ROWS = 16  # rows between the saved hash states of a frame


def _hash_in_blocks(arr: np.ndarray) -> tuple[str, list[Any]]:
    """:func:`image_hash` of a C-contiguous image, with the hash state before each block
    of ``BLOCK_ROWS`` rows (SHA-256 of the pieces in order is SHA-256 of the whole)."""
    h = hashlib.sha256()
    h.update(_header(arr))
    rows = arr.reshape(arr.shape[0], -1)
    states = []
    for r in range(0, len(rows), BLOCK_ROWS):
        states.append(h.copy())
        h.update(rows[r:r + BLOCK_ROWS].data.cast("B"))
    return h.hexdigest(), states


class Prehashed:
    """An image's :class:`FrameHashes` entry computed ahead (:func:`prehash`), tied to that
    very array object: SHA-256 releases the GIL, so a decoding thread can hash a frame
    while the agent works on the one before it."""

    __slots__ = ("digest", "image", "states")

    def __init__(self, image: np.ndarray, digest: str, states: list[Any] | None) -> None:
        self.image, self.digest, self.states = image, digest, states


def prehash(image: np.ndarray) -> Prehashed:
    """``image``'s hash as :meth:`FrameHashes.get` computes it, for :meth:`FrameHashes.put`
    (safe on any thread: it only reads the pixels)."""
    if image.flags.c_contiguous and image.ndim >= 2 and len(image):
        digest, states = _hash_in_blocks(image)
        return Prehashed(image, digest, states)
    return Prehashed(image, image_hash(image), None)


def _first_changed_row(a: np.ndarray, b: np.ndarray) -> int | None:
    """The first row where two C-contiguous images of one shape and dtype differ."""
    kern = compiled.kernels()
    if kern is not None:  # stops at the first change, where numpy compares every row
        at = kern.first_difference(a, b)
        return None if at < 0 else at // (a.nbytes // a.shape[0])
    ra, rb = a.reshape(a.shape[0], -1).view(np.uint8), b.reshape(b.shape[0], -1).view(np.uint8)
    if ra.shape[1] % 8 == 0:  # compare eight bytes at a time
        ra, rb = ra.view(np.uint64), rb.view(np.uint64)
    changed = np.flatnonzero((ra != rb).any(axis=1))
    return int(changed[0]) if len(changed) else None


class FrameHashes:
    """Each image of a step hashed once, however many of the step's requests carry it.

    An entry is the image object itself (held, so its ``id`` cannot be reused) and the
    step it was hashed at: the same array in a later step (a robot loop refilling its
    buffer) is hashed again. Within a step the agent never writes to its frame.

    An image drawn on a copy of a frame (the arrows Exec-VLM sees) can be declared
    with :meth:`derived`: its hash then resumes from the frame's saved hash state at
    the first row the drawing changed, instead of hashing the unchanged rows again
    (the rows are compared, so the digest is the image's own, whatever was drawn).
    """

    def __init__(self, size: int = 8) -> None:
        self.size = size
        self._entries: dict[int, tuple[np.ndarray, int, str, list[Any] | None]] = {}
        self._bases: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def derived(self, image: np.ndarray, base: np.ndarray) -> None:
        """Declare ``image`` a copy of ``base`` with some rows drawn on."""
        self._bases[id(image)] = (image, base)
        while len(self._bases) > self.size:
            del self._bases[next(iter(self._bases))]

    def put(self, pre: Prehashed, step: int) -> None:
        """Take ``pre`` as its image's entry at ``step``, as if :meth:`get` had hashed it
        (the same digest: computed from the same pixels, only earlier). Only that array
        object gets the entry; a copy of it, or another array, is still hashed."""
        self._store(pre.image, step, pre.digest, pre.states)

    def get(self, image: np.ndarray, step: int | None) -> str:
        if step is None:
            return image_hash(image)
        hit = self._entries.get(id(image))
        if hit is not None and hit[0] is image and hit[1] == step:
            return hit[2]
        digest, states = self._hash(image, step)
        self._store(image, step, digest, states)
        return digest

    def _store(self, image: np.ndarray, step: int, digest: str,
               states: list[Any] | None) -> None:
        self._entries.pop(id(image), None)
        self._entries[id(image)] = (image, step, digest, states)
        while len(self._entries) > self.size:
            del self._entries[next(iter(self._entries))]

    def _hash(self, image: np.ndarray, step: int) -> tuple[str, list[Any] | None]:
        if not (image.flags.c_contiguous and image.ndim >= 2 and len(image)):
            return image_hash(image), None
        pair = self._bases.get(id(image))
        base = self._entries.get(id(pair[1])) if pair is not None and pair[0] is image else None
        if pair is not None and base is not None and base[0] is pair[1] and base[1] == step \
                and base[3] is not None and base[0].shape == image.shape \
                and base[0].dtype == image.dtype:
            first = _first_changed_row(image, base[0])
            if first is None:
                return base[2], base[3]
            block = first // BLOCK_ROWS
            h = base[3][block].copy()
            h.update(image.reshape(len(image), -1)[block * BLOCK_ROWS:].data.cast("B"))
            return h.hexdigest(), None
        return _hash_in_blocks(image)


FRAME_HASHES = FrameHashes()


def _generation(cfg: GenerationConfig) -> dict[str, str]:
    return {"temperature": format(cfg.temperature, ".6g"), "top_p": format(cfg.top_p, ".6g"),
            "max_output_tokens": str(int(cfg.max_output_tokens))}


class Payload(TypedDict):
    """What a request's key hashes, but the ordinal."""

    v: int
    model: str
    role: str
    generation: dict[str, str]
    prompt: str
    images: list[str]  # the frames' hashes


def base_payload(request: VlmRequest) -> Payload:
    """Everything in the key but the ordinal."""
    return {"v": KEY_VERSION, "model": request.model, "role": request.role,
            "generation": _generation(request.generation), "prompt": request.prompt,
            "images": [FRAME_HASHES.get(im, request.step) for im in request.images]}


def canonical(payload: Mapping[str, object]) -> str:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def key_from_payload(payload: Payload, ordinal: int) -> str:
    return hashlib.sha256(canonical({**payload, "ordinal": int(ordinal)}).encode()).hexdigest()


def request_key(request: VlmRequest, ordinal: int) -> str:
    return key_from_payload(base_payload(request), ordinal)
