"""Both embedders embed: the default MiniLM from its package, CLIP in the clip venv."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from doraemon_replay.vlm.embedders import first_words


def test_first_words():
    assert first_words("a b  c\nd e", 3) == "a b c"


@pytest.fixture(scope="module")
def minilm():
    from doraemon_replay.vlm.embedders import MiniLmEmbedder

    return MiniLmEmbedder()


def test_minilm_embeds_offline_exactly_and_meaningfully(minilm):
    a = minilm.embed("a grey sofa in the living room")
    assert a.dtype == np.float32 and a.shape == (384,)
    assert abs(float(np.linalg.norm(a)) - 1.0) < 1e-5
    assert np.array_equal(a, minilm.embed("a grey sofa in the living room"))  # bit for bit
    couch = minilm.embed("a couch next to the television")
    toilet = minilm.embed("a white toilet in a small bathroom")
    assert float(a @ couch) > float(a @ toilet)


clip = pytest.mark.clip


@clip
def test_clip_random_weights_and_a_saved_checkpoint(tmp_path):
    if importlib.util.find_spec("open_clip") is None:
        pytest.fail("open_clip is not installed: run the clip tests with make test-clip")
    import torch

    from doraemon_replay.vlm.embedders import ClipEmbedder

    torch.manual_seed(0)
    random = ClipEmbedder()
    text = random.embed("a plant on the desk")
    assert text.shape == (512,) and text.dtype == np.float32
    image = random.embed_image(np.full((90, 160, 3), 128, np.uint8))
    assert image.shape == (512,) and abs(float(np.linalg.norm(image)) - 1) < 1e-5
    ckpt = tmp_path / "vit-b-32.pt"
    torch.save(random._model.state_dict(), ckpt)
    loaded = ClipEmbedder(ckpt)
    assert loaded.name.endswith("vit-b-32.pt")
    assert np.allclose(loaded.embed("a plant on the desk"), text, atol=1e-6)
    assert np.allclose(loaded.embed_image(np.full((90, 160, 3), 128, np.uint8)), image, atol=1e-5)


_POLICY_PROBE = """
import os, sys
from doraemon_replay.vlm.embedders import MiniLmEmbedder
assert "torch" not in sys.modules
e = MiniLmEmbedder()
print(os.environ.get("OMP_WAIT_POLICY"))
print(e.embed("a grey sofa in the living room").tobytes().hex())
"""


def _probe(policy: str | None) -> tuple[str, str]:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if policy is not None:
        env["OMP_WAIT_POLICY"] = policy
    out = subprocess.run([sys.executable, "-c", _POLICY_PROBE], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    return out[0], out[1]


def test_torch_threads_sleep_when_idle_and_embeddings_do_not_change():
    # Spinning OpenMP threads took a fifth of a recording's CPU; the policy must be set
    # before torch loads, must not override the user's, and must not change a bit.
    policy, passive = _probe(None)
    assert policy == "PASSIVE"
    kept, active = _probe("ACTIVE")
    assert kept == "ACTIVE"
    assert passive == active
