"""The records' JSON decoding (msgspec): strict JSON, the standard library's values where it
decodes, and a BadRecord (exit 3), never another error, for every text it refuses."""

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

from doraemon_replay.log.records import RECORD_TYPES
from doraemon_replay.log.validate import BadRecord, decode_record, loads

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
LOG = Path("x.mcap")


def _loads(data: Any) -> Any:
    return loads(LOG, "/doraemon/step", data, 0)


def _agrees(data: bytes) -> None:
    """Decoded as the standard library decodes it, or refused as a BadRecord."""
    try:
        expected = json.loads(data)
    except (ValueError, RecursionError):
        expected = BadRecord
    for given_ in (data, memoryview(data).toreadonly()):
        try:
            got = _loads(given_)
        except BadRecord:
            continue  # strict JSON: NaN, Infinity, 1e400, a lone surrogate are refused
        assert expected is not BadRecord, data
        assert repr(got) == repr(expected), data


def test_every_record_of_the_fixtures_decodes_to_its_type_and_values():
    n = 0
    for path in sorted(FIXTURES.rglob("*.mcap")):
        with path.open("rb") as fh:
            for _, channel, msg in make_reader(fh).iter_messages():
                if channel.topic in RECORD_TYPES:
                    data = bytes(msg.data)
                    rec = decode_record(path, channel.topic, data, msg.log_time)
                    written = json.loads(data)
                    out = rec.to_json()
                    assert {k: out[k] for k in written} == written
                    assert repr(_loads(data)) == repr(written)
                    n += 1
    assert n > 500


EDGES = [
    b'{"a":1,"b":2,"a":3}',  # a repeated key: the last value
    b'{"a":18446744073709551615}', b'{"a":18446744073709551616}',  # u64 max, and beyond
    b'{"a":-9223372036854775808}', b'{"a":-9223372036854775809}',  # i64 min, and beyond
    b"123456789012345678901234", b"-123456789012345678901234",  # a bare long integer
    b'{"a":[1,99999999999999999999999,2]}', b"[18446744073709551616]", b"[[-99999999999999999999]]",
    b'{"a":1.2345678901234567890123}', b'{"a":-0.0032007848704109776}',  # long fractions
    b'{"a":12345678901234567890.5}', b'{"a":1e+1234567890123456789}',
    b'{"a":NaN}', b'{"a":Infinity}', b'{"a":-Infinity}', b'{"a":1e400}', b'{"a":-1e400}',
    b'{"a":1e-400}', b'{"a":1.7976931348623159e308}', b'{"a":5e-324}', b'{"a":-0.0}',
    b'{"a":"\\ud800"}', b'{"a":"\\udfff\\ud800"}', b'{"a":"\\ud83d\\ude00"}',
    b'{"a":"\xed\xa0\x80"}', b'{"a":"\xff"}', b'\xef\xbb\xbf{"a":1}', b'{"a":"\t"}',
    b'{"a":1} x', b'{"a":', b"", b'{"a":"\\u0000"}', "{\"é\":\"ü\"}".encode(),
    '{"a":"😀"}'.encode("utf-16"), b"[" * 5000 + b"]" * 5000,
    b'{"a":' * 5000 + b"1" + b"}" * 5000, b'{"k":"12345678901234567890123"}',
]


@pytest.mark.parametrize("data", EDGES, ids=range(len(EDGES)))
def test_edge_cases_decode_as_json_loads_or_are_a_bad_record(data):
    _agrees(data)


@pytest.mark.parametrize("data", EDGES, ids=range(len(EDGES)))
def test_edge_cases_as_a_record_are_a_bad_record_never_a_crash(data):
    for topic in set(RECORD_TYPES) - {"/doraemon/timing"}:  # a timing record needs no key
        with pytest.raises(BadRecord):
            decode_record(LOG, topic, data, 0)


def test_a_nan_names_its_field_where_the_standard_library_reads_it():
    text = b'{"step":1,"t_ns":0,"pose":{"x":NaN,"y":0.0,"z":0.0,"yaw":0.0}}'
    with pytest.raises(BadRecord, match=r"at step 1: \$\.pose\.x: nan is not a finite number"):
        decode_record(LOG, "/doraemon/step", text, 0)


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
        _agrees(b'{"v":%s,"w":[%s]}' % (text.encode(), text.encode()))


_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True)
    | st.text(st.characters(codec=None)),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=5), inner,
                                                                 max_size=5),
    max_leaves=30)


@settings(max_examples=300, deadline=None)
@given(_json, st.booleans(), st.sampled_from([(",", ":"), (", ", ": "), (",", " : ")]))
def test_any_value_the_standard_library_writes(value, ascii_only, separators):
    _agrees(json.dumps(value, ensure_ascii=ascii_only, separators=separators)
            .encode("utf-8", "surrogatepass"))


def test_odd_memoryviews_decode_as_their_bytes_or_are_a_bad_record():
    views = [
        memoryview('{"a": 1}'.encode("utf-16-le")).cast("H"),
        memoryview(b" ".join(bytes([c]) for c in b'{"a":1}'))[::2],  # not contiguous
        memoryview(b'{"a":1}\x00').cast("B", (2, 4)),  # two-dimensional
        memoryview(b'{"a":1}').cast("b"), memoryview(b'{"a":1}').cast("c"),
        memoryview(b'xx{"a":1}yy')[2:-2],
        memoryview(b'{"a":"\xed\xa0\x80"}'), memoryview(b'{"a":"\xc0\x80"}'),
    ]
    for view in views:
        try:
            got = _loads(view)
        except BadRecord:
            continue
        assert got == json.loads(bytes(view)), view
