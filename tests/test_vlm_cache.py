"""The response cache: keys, record -> replay, ordinals, misses with diffs, files."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from doraemon_replay.errors import InputError, UsageError
from doraemon_replay.log.records import VlmRecord
from doraemon_replay.vlm.cache import CachedVlm, CacheMiss, ResponseCache
from doraemon_replay.vlm.keys import image_hash, request_key
from doraemon_replay.vlm.types import GenerationConfig, VlmRequest, VlmResponse


class CountingBackend:
    """A stand-in for a temperature-1 model: a new answer every call."""

    name = "counting"
    source = "live"

    def __init__(self) -> None:
        self.calls = 0

    def generate(self, request: VlmRequest) -> VlmResponse:
        self.calls += 1
        return VlmResponse(text=f'answer {self.calls} {{"action": {self.calls % 3}}}',
                           source="live", model="m", input_tokens=3, output_tokens=2,
                           latency_ms=12.5)


IMG = np.zeros((4, 4, 3), np.uint8)


def req(prompt: str, step: int = 0, role: str = "exec") -> VlmRequest:
    return VlmRequest(role=role, model="m", prompt=prompt, images=(IMG,), step=step)  # type: ignore[arg-type]


def test_record_then_replay_gives_the_same_answers_in_order():
    records = []
    rec = CachedVlm(CountingBackend(), mode="record", sink=records.append)
    asked = [req("a", 0), req("b", 1), req("a", 2), req("a", 3)]  # "a" three times
    first = [rec.generate(r).text for r in asked]
    assert len(set(first)) == 4  # the same question keeps every distinct answer
    assert [r.ordinal for r in records] == [0, 0, 1, 2]
    assert all(r.source == "live" and r.latency_ms == 12.5 for r in records)
    play = CachedVlm(None, ResponseCache(records), mode="replay")
    again = [play.generate(r) for r in asked]
    assert [a.text for a in again] == first
    assert all(a.source == "cache" and a.latency_ms is None for a in again)


def test_changed_prompt_misses_with_a_useful_diff():
    records = []
    CachedVlm(CountingBackend(), mode="record", sink=records.append).generate(
        req("Task: find sofa\nMemory:\n- kitchen 2.0 m\nArrows: 1, 2", step=4))
    play = CachedVlm(None, ResponseCache(records), mode="replay")
    with pytest.raises(CacheMiss) as exc:
        play.generate(req("Task: find sofa\nMemory:\n- bedroom 3.5 m\nArrows: 1, 2", step=4))
    msg = str(exc.value)
    assert "step 4" in msg and "role exec" in msg and exc.value.key[:16] in msg
    assert "-- kitchen 2.0 m" in msg and "+- bedroom 3.5 m" in msg
    assert exc.value.exit_code == 1
    with pytest.raises(CacheMiss, match="no answer for this role"):
        play.generate(req("x", role="caption"))


def test_fallback_answers_misses_from_the_backend():
    records = []
    CachedVlm(CountingBackend(), mode="record", sink=records.append).generate(req("a"))
    backend = CountingBackend()
    fb = CachedVlm(backend, ResponseCache(records), mode="fallback")
    assert fb.generate(req("a")).source == "cache"
    assert fb.generate(req("new")).source == "live" and backend.calls == 1


def test_key_ignores_dict_order_and_encodings_but_not_pixels():
    a = VlmRequest(role="stop", model="m", prompt="p", images=(IMG,),
                   generation=GenerationConfig(temperature=0.1 + 0.2))
    b = VlmRequest(role="stop", model="m", prompt="p", images=(IMG.copy(),),
                   generation=GenerationConfig(temperature=0.3))
    assert request_key(a, 0) == request_key(b, 0)  # 0.1 + 0.2 formats as 0.3
    assert request_key(a, 0) != request_key(a, 1)
    other = IMG.copy()
    other[0, 0, 0] = 1
    assert image_hash(other) != image_hash(IMG)
    assert image_hash(IMG) != image_hash(IMG.astype(np.uint16))
    # The documented recipe, written out by hand: changing it must bump KEY_VERSION.
    canonical = ('{"generation":{"max_output_tokens":"1024","temperature":"1","top_p":"0.8"},'
                 '"images":[],"model":"m","ordinal":0,"prompt":"p","role":"exec","v":1}')
    assert request_key(VlmRequest(role="exec", model="m", prompt="p"), 0) == (
        hashlib.sha256(canonical.encode()).hexdigest())


def test_cache_file_round_trip_and_bad_files(tmp_path):
    records = []
    CachedVlm(CountingBackend(), mode="record", sink=records.append).generate(req("a"))
    path = tmp_path / "c.vlmcache.jsonl"
    ResponseCache(records).save(path)
    loaded = ResponseCache.load(path)
    assert loaded.records() == records
    bad = tmp_path / "bad.jsonl"
    bad.write_bytes(b"\x00\xff random")
    with pytest.raises(InputError):
        ResponseCache.load(bad)
    newer = tmp_path / "newer.jsonl"
    newer.write_text('{"format": "doraemon-vlm-cache", "version": 9}\n')
    with pytest.raises(InputError, match="newer"):
        ResponseCache.load(newer)


def test_modes_are_checked():
    with pytest.raises(UsageError):
        CachedVlm(CountingBackend(), mode="sometimes")  # type: ignore[arg-type]
    with pytest.raises(UsageError):
        CachedVlm(None, mode="record")


# A cache file as the toolkit wrote it before the cache held typed records (commit cbb9c35),
# from the answers of _Scripted below: the file format is unchanged, so it reads and writes
# back byte for byte, and today's cache writes the same file from the same answers.
OLD_CACHE_FILE = Path(__file__).parent / "data" / "cache-v1.vlmcache.jsonl"


class _Scripted:
    name = "scripted"
    source = "live"

    def __init__(self) -> None:
        self.n = 0

    def generate(self, request: VlmRequest) -> VlmResponse:
        self.n += 1
        injected = ({"kind": "swap", "detail": "1<->2"},) if self.n == 2 else ()
        return VlmResponse(text=f'ans {self.n} "\u00e9" {{"action": {self.n}}}', source="live",
                           model="m", input_tokens=7, output_tokens=self.n,
                           latency_ms=12.5 * self.n, injected=injected)


def test_the_cache_file_format_is_unchanged_and_records_are_typed(tmp_path):
    old = OLD_CACHE_FILE
    loaded = ResponseCache.load(old)
    assert len(loaded) == 4 and all(isinstance(r, VlmRecord) for r in loaded.records())
    again = tmp_path / "again.vlmcache.jsonl"
    loaded.save(again)
    assert again.read_bytes() == old.read_bytes()

    image = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
    first: list[VlmRecord] = []
    vlm = CachedVlm(_Scripted(), mode="record", sink=first.append)
    for _ in range(2):
        vlm.generate(VlmRequest(role="exec", model="m", prompt="where?\nnext", images=(image,),
                                step=0))
    vlm.generate(VlmRequest(role="caption", model="m", prompt="say"))
    second: list[VlmRecord] = []
    rerun = CachedVlm(_Scripted(), ResponseCache(first), mode="fallback", sink=second.append)
    rerun.generate(VlmRequest(role="exec", model="m", prompt="where?\nnext", images=(image,),
                              step=0))
    rerun.generate(VlmRequest(role="stop", model="m", prompt="stop?", step=3))
    assert all(isinstance(r, VlmRecord) for r in first + second)
    assert second[0] == first[0]  # a hit re-records the record it read
    today = tmp_path / "today.vlmcache.jsonl"
    ResponseCache(first + second).save(today)
    assert today.read_bytes() == old.read_bytes()


def test_a_cache_record_that_breaks_the_record_rules_is_refused(tmp_path):
    bad = tmp_path / "bad.vlmcache.jsonl"
    header, record = OLD_CACHE_FILE.read_text(encoding="utf-8").splitlines()[:2]
    bad.write_text(header + "\n" + record.replace('"latency_ms": 12.5', '"latency_ms": -1') + "\n",
                   encoding="utf-8")
    with pytest.raises(InputError, match=r"damaged cache record \(\$\.latency_ms"):
        ResponseCache.load(bad)
