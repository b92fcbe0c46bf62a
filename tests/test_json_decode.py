"""The records' JSON decoder gives ``json.loads``'s values (or its errors), with orjson or without."""

from __future__ import annotations

import json
import math
import random
import struct
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from doraemon_replay.log import json_decode
from doraemon_replay.log.json_decode import loads

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


def _outcome(fn: Any, data: Any) -> tuple[str, str]:
    """(repr of the value, "") or ("", the exception's type and message)."""
    try:
        return repr(fn(data)), ""
    except Exception as exc:  # the very error matters too
        return "", f"{type(exc).__name__}: {exc}"


def _same(data: bytes) -> None:
    expected = _outcome(json.loads, data)
    assert _outcome(loads, data) == expected
    assert _outcome(loads, memoryview(data).toreadonly()) == expected


def test_orjson_is_what_decodes():
    assert json_decode.orjson is not None  # a dependency: the speed comes from it


def test_every_record_of_the_fixtures_decodes_as_json_loads_decodes_it():
    n = 0
    for path in sorted(FIXTURES.rglob("*.mcap")):
        with path.open("rb") as fh:
            for _, channel, msg in make_reader(fh).iter_messages():
                if channel.message_encoding == "json":
                    _same(bytes(msg.data))
                    n += 1
    assert n > 500


EDGES = [
    b'{"a":1,"b":2,"a":3}',  # a repeated key: the last value, at the first place
    b'{"a":18446744073709551615}', b'{"a":18446744073709551616}',  # u64 max, and beyond
    b'{"a":-9223372036854775808}', b'{"a":-9223372036854775809}',  # i64 min, and beyond
    b"123456789012345678901234", b"-123456789012345678901234",  # a bare long integer
    b'{"a":[1,99999999999999999999999,2]}', b"[18446744073709551616]", b"[[-99999999999999999999]]",
    b'{"a":[18446744073709551616]}', b"{18446744073709551616}",
    b'{"a":1.2345678901234567890123}', b'{"a":-0.0032007848704109776}',  # long fractions
    b'{"a":12345678901234567890.5}', b'{"a":1e+1234567890123456789}',
    b'{"a":NaN}', b'{"a":Infinity}', b'{"a":-Infinity}', b'{"a":1e400}', b'{"a":-1e400}',
    b'{"a":1e-400}', b'{"a":1.7976931348623159e308}', b'{"a":5e-324}', b'{"a":-0.0}',
    b'{"a":"\\ud800"}', b'{"a":"\\udfff\\ud800"}', b'{"a":"\\ud83d\\ude00"}',
    b'{"a":"\xed\xa0\x80"}',  # a surrogate written as UTF-8 (what surrogatepass reads)
    b'{"a":"\xff"}', b'\xef\xbb\xbf{"a":1}', b'{"a":"\t"}', b'{"a":1} x', b'{"a":', b"",
    b'{"a":"\\u0000"}', "{\"é\":\"ü\"}".encode(), '{"a":"😀"}'.encode("utf-16"),
    b"[" * 5000 + b"]" * 5000, b'{"k":"12345678901234567890123"}',  # digits in a string
]


@pytest.mark.parametrize("data", EDGES, ids=range(len(EDGES)))
def test_edge_cases_decode_or_fail_as_json_loads_does(data):
    _same(data)


def test_the_standard_library_alone_decodes_the_same(monkeypatch):
    monkeypatch.setattr(json_decode, "orjson", None)
    for data in EDGES:
        _same(data)


def test_floats_from_random_bits_and_random_decimals():
    rng = random.Random(7)
    for i in range(20000):
        if i % 2:
            x = struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0]
            if not math.isfinite(x):
                continue
            text = repr(x)
        else:
            digits = "".join(rng.choice("0123456789") for _ in range(rng.randint(1, 25)))
            text = f"{digits[0]}.{digits[1:] or '0'}e{rng.randint(-330, 310)}"
        _same(b'{"v":%s,"w":[%s]}' % (text.encode(), text.encode()))


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True)
    | st.text(st.characters(codec=None)),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=5), inner,
                                                                 max_size=5),
    max_leaves=30)


@settings(max_examples=300, deadline=None)
@given(_json, st.booleans(), st.sampled_from([(",", ":"), (", ", ": "), (",", " : ")]))
def test_any_value_the_standard_library_writes(value, ascii_only, separators):
    _same(json.dumps(value, ensure_ascii=ascii_only, separators=separators)
          .encode("utf-8", "surrogatepass"))
