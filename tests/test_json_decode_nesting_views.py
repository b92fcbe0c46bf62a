"""``json_decode.loads`` against ``json.loads`` where a hostile review found them apart:
nesting deeper than the stack allows, and memoryviews that are not plain bytes."""

from __future__ import annotations

import json
import sys

import pytest

from doraemon_replay.log.json_decode import loads


def _outcome(fn, data):
    try:
        value = fn(data)
    except Exception as exc:  # the exception is the outcome compared
        return "raises", type(exc).__name__
    return "value", type(value).__name__, len(value) if isinstance(value, list | dict) else value


def _at_depth(frames, fn):
    return _at_depth(frames - 1, fn) if frames else fn()


@pytest.mark.parametrize("frames", [0, 100, 400])
def test_loads_deep_nesting_raises_as_json_loads_does(frames):
    # orjson decodes up to 1024 levels; json.loads raises RecursionError sooner (with the
    # default limit of 1000, near 990 levels at the top of the stack): a record that deep
    # decoded where it was a BadRecord before.
    limit = sys.getrecursionlimit()
    for depth in range(limit - frames - 60, 1030, 7):
        for text in (b"[" * depth + b"]" * depth, b'{"a":' * depth + b"1" + b"}" * depth):
            ref = _at_depth(frames, lambda text=text: _outcome(json.loads, text))
            # loads adds a frame of its own before json.loads: compare one level less deep
            got = _at_depth(max(frames - 1, 0), lambda text=text: _outcome(loads, text))
            if ref[0] == "raises":
                assert got == ref, depth
            else:
                assert got == ref or got == ("raises", "RecursionError"), depth


def test_loads_odd_memoryviews_as_json_loads_of_their_bytes():
    utf16 = '{"a": 1}'.encode("utf-16-le")
    spaced = b" ".join(bytes([c]) for c in b'{"a":NaN}')
    views = [
        memoryview(utf16).cast("H"),  # the same bytes, read as UTF-16 by json.loads
        memoryview(spaced)[::2],  # not contiguous
        memoryview(b'{"a":1}\x00').cast("B", (2, 4)),  # two-dimensional
        memoryview(b'{"a":NaN}').cast("b"),
        memoryview(b'{"a":NaN}').cast("c"),
        memoryview(b'xx{"a":NaN}yy')[2:-2],
        memoryview(b'{"a":"\xed\xa0\x80"}'),  # a UTF-8 encoded surrogate
        memoryview(b'{"a":"\xc0\x80"}'),  # overlong
    ]
    for view in views:
        assert repr(_outcome(loads, view)) == repr(_outcome(json.loads, bytes(view))), view
