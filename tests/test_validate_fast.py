"""The records' typed decoder: it accepts every record of the golden logs, and refuses a
number that is not finite, or past 64 bits, or past the bounds, wherever a record holds it
(typed fields and free-form ones alike), always as a BadRecord (never another error)."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from doraemon_replay.log.reader import EpisodeLog, chunk_messages
from doraemon_replay.log.records import RECORD_TYPES, decode
from doraemon_replay.log.validate import BadRecord, decode_record
from doraemon_replay.numeric.quantize import depth_to_mm

GOLDEN = sorted(Path(__file__).resolve().parent.parent.glob("fixtures/golden*/*.mcap"))
NOT_FINITE: list[Any] = [math.nan, math.inf, -math.inf, 2**70, -(2**70), 1e300, -1e300]
ODD_VALUES: list[Any] = [None, True, False, 0, -1, 0.5, "", "x", [], [1.0], {}, {"a": 1},
                         10**9 + 1, "move", "node", [0.0, 0.0], [math.nan, 0.0]]


def _records() -> list[tuple[str, bytes]]:
    from mcap.reader import make_reader

    out = []
    for path in GOLDEN[:3]:
        with path.open("rb") as fh:
            out += [(ch.topic, bytes(msg.data)) for _, ch, msg in make_reader(fh).iter_messages()
                    if ch.topic in RECORD_TYPES]
    return out


def _paths(v: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(v, dict):
        for k, x in v.items():
            out += _paths(x, (*prefix, k))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            out += _paths(x, (*prefix, i))
    return out


def _replace(v: Any, path: tuple[Any, ...], value: Any) -> Any:
    if not path:
        return value
    out = copy.deepcopy(v)
    at = out
    for key in path[:-1]:
        at = at[key]
    at[path[-1]] = value
    return out


def test_the_decoder_accepts_every_golden_record() -> None:
    records = _records()
    assert records
    for topic, data in records:
        assert isinstance(decode(topic, data), RECORD_TYPES[topic])


def test_a_number_that_is_not_finite_is_refused_wherever_it_is() -> None:
    rng = np.random.default_rng(15)
    records = _records()
    tried = accepted = 0
    for topic, data in records[:: max(1, len(records) // 60)]:
        value = json.loads(data)
        paths = _paths(value)
        for j in rng.choice(len(paths), size=min(len(paths), 25), replace=False):
            path = paths[int(j)]
            for bad in NOT_FINITE:
                text = json.dumps(_replace(value, path, bad)).encode()
                with pytest.raises(BadRecord):
                    decode_record(Path("x.mcap"), topic, text, 0)
                tried += 1
            for odd in ODD_VALUES:  # a value of another shape: a record or a BadRecord
                text = json.dumps(_replace(value, path, odd)).encode()
                try:
                    decode_record(Path("x.mcap"), topic, text, 0)
                    accepted += 1
                except BadRecord:
                    pass
    assert tried > 1000 and accepted > 100  # the mutations did reach the fields


def test_a_key_no_field_names_is_kept_at_the_top_and_checked_everywhere() -> None:
    topic, data = next((t, d) for t, d in _records() if t == "/doraemon/step")
    value = json.loads(data)
    rec = decode(topic, json.dumps({**value, "note": {"a": [1, 2.5]}}).encode())
    assert rec.extra == {"note": {"a": [1, 2.5]}} and rec.to_json()["note"] == {"a": [1, 2.5]}
    for bad in ({**value, "note": {"a": [1, 2**70]}}, {**value, "note": math.nan}):
        with pytest.raises(BadRecord, match="note"):
            decode_record(Path("x.mcap"), topic, json.dumps(bad).encode(), 0)
    # A nested shape drops a key it does not know (its value still finite).
    nested = _replace(value, ("pose",), {**value["pose"], "roll": 0.5})
    assert decode(topic, json.dumps(nested).encode()).pose.x == value["pose"]["x"]


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int32])
def test_depth_to_mm_keeps_its_values(dtype: type) -> None:
    rng = np.random.default_rng(3)
    d = rng.uniform(-1.0, 80.0, (90, 160))
    if dtype is not np.int32:
        d.flat[rng.integers(0, d.size, 500)] = np.nan
        d.flat[rng.integers(0, d.size, 50)] = np.inf
        d.flat[rng.integers(0, d.size, 50)] = -np.inf
        d.flat[:20] = [0.0005, 0.0015, 1e-4, 65.5355, 65.5365, 0.0, -0.0, 1.2345, 2.0005,
                       3.0, 1e-9, 7.7775, 65.535, 65.536, 100.0, 0.5, 0.0004999, 1.0, 4.9995,
                       2.5]
    d = d.astype(dtype)
    with np.errstate(invalid="ignore"):
        sane = np.where(np.isfinite(d.astype(np.float64)) & (d > 0),
                        np.rint(d.astype(np.float64) * 1000.0), 0.0)
    expected = np.clip(sane, 0, 65535).astype(np.uint16)
    assert np.array_equal(depth_to_mm(d), expected)


def test_chunk_messages_match_the_mcap_library() -> None:
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk
    from mcap.records import Message as McapMessage
    from mcap.stream_reader import breakup_chunk

    with EpisodeLog(GOLDEN[0]) as log:
        for index in log.summary.chunk_indexes:
            with GOLDEN[0].open("rb") as fh:
                fh.seek(index.chunk_start_offset + 9)
                chunk = Chunk.read(ReadDataStream(fh))
            theirs = [m for m in breakup_chunk(chunk, validate_crc=True)
                      if isinstance(m, McapMessage)]
            assert chunk_messages(chunk, None) == theirs
            some = {theirs[0].channel_id} if theirs else set()
            assert chunk_messages(chunk, some) == [m for m in theirs if m.channel_id in some]


def test_logs_of_one_recording_share_their_checked_config_but_each_is_checked(tmp_path):
    import json

    from doraemon_replay.config import Config
    from doraemon_replay.log.validate import BadRecord
    from tests.log_surgery import load, write

    base = load(GOLDEN[0])
    a, b = write(base, tmp_path / "a.mcap", {}), write(base, tmp_path / "b.mcap", {})
    with EpisodeLog(a) as la, EpisodeLog(b) as lb:
        assert la.config is lb.config  # the second log's config text was built before
        assert la.config == Config.from_dict(json.loads(base.metadata["config"]))
    # A text never seen is checked and built anew: another config, a bad one, a bad house.
    other = json.loads(base.metadata["config"])
    other["retrieval"]["top_k"] = other["retrieval"]["top_k"] + 1
    c = write(base, tmp_path / "c.mcap", {},
              metadata={**base.metadata, "config": json.dumps(other, sort_keys=True)})
    with EpisodeLog(c) as lc:
        assert lc.config.retrieval.top_k == other["retrieval"]["top_k"]
    for field, bad in (("config", {**other, "retrieval": {"top_k": -3}}),
                       ("house", [1, 2])):
        d = write(base, tmp_path / f"bad_{field}.mcap", {},
                  metadata={**base.metadata, field: json.dumps(bad)})
        for _ in range(2):  # a text that failed is never remembered as passing
            with pytest.raises(BadRecord, match=f"metadata {field}"):
                EpisodeLog(d)


def test_metadata_nested_past_the_stack_is_a_bad_record_not_a_crash(tmp_path):
    from doraemon_replay.log.validate import BadRecord
    from tests.log_surgery import load, write

    base = load(GOLDEN[0])
    deep = write(base, tmp_path / "deep.mcap", {},
                 metadata={**base.metadata, "task": "[" * 100_000 + "]" * 100_000})
    with pytest.raises(BadRecord, match="metadata task"):
        EpisodeLog(deep)
