"""The record checks' fast path: ``Rule.ok`` never accepts what ``Rule.check`` rejects, and
accepts every record of the golden logs (so their reading never takes the slow path)."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from doraemon_replay.log import rules as r
from doraemon_replay.log.reader import EpisodeLog, chunk_messages
from doraemon_replay.log.records import RECORD_TYPES
from doraemon_replay.quantize import depth_to_mm

GOLDEN = sorted(Path(__file__).resolve().parent.parent.glob("fixtures/golden*/*.mcap"))
ODD_VALUES: list[Any] = [None, True, False, 0, -1, 2**70, -(2**70), 1e300, -1e300, math.nan,
                         math.inf, -math.inf, 0.5, "", "x", [], [1.0], {}, {"a": 1}, 10**9 + 1,
                         "move", "node", [0.0, 0.0], [math.nan, 0.0]]


def _records() -> list[tuple[str, Any]]:
    out = []
    for path in GOLDEN[:3]:
        with EpisodeLog(path) as log:
            out += [(m.topic, m.data) for m in log.messages() if isinstance(m.data, dict)
                    and m.topic in RECORD_TYPES]
    return out


def _checked(rule: r.Rule, value: Any) -> bool:
    try:
        rule.check(value, "")
    except r.Bad:
        return False
    return True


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


def test_the_fast_path_accepts_every_golden_record() -> None:
    records = _records()
    assert records
    for topic, data in records:
        rule = RECORD_TYPES[topic].rule()
        assert rule.ok(data), (topic, RECORD_TYPES[topic].problem(data))


def test_the_fast_path_never_accepts_a_record_the_check_rejects() -> None:
    rng = np.random.default_rng(15)
    records = _records()
    tried = rejected = 0
    for topic, data in records[:: max(1, len(records) // 60)]:
        rule = RECORD_TYPES[topic].rule()
        paths = _paths(data)
        for j in rng.choice(len(paths), size=min(len(paths), 25), replace=False):
            path = paths[int(j)]
            for value in ODD_VALUES:
                bad = _replace(data, path, value)
                ok, checked = rule.ok(bad), _checked(rule, bad)
                assert not ok or checked, (topic, path, value)
                tried += 1
                rejected += not checked
            if path:  # a key or an item dropped
                parent = copy.deepcopy(data)
                at = parent
                for key in path[:-1]:
                    at = at[key]
                del at[path[-1]]
                assert not rule.ok(parent) or _checked(rule, parent), (topic, path, "dropped")
    assert tried > 1000 and rejected > 100  # the mutations did reach the rules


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


def test_the_fast_path_checks_each_key_beside_the_named_ones() -> None:
    inner = r.Obj({"d": r.Integer(0, 9)}, {"e": r.Nullable(r.STRING)})
    rule = r.Obj({"a": r.Integer(0, 9)}, {"b": r.Number(-1.0, 1.0), "c": r.Nullable(inner),
                                         "f": r.Array(inner)})
    values: list[Any] = [
        {"a": 1}, {"a": 1, "b": 0.5}, {"a": 1, "b": 2.0}, {"a": 1, "zz": math.nan},
        {"a": 1, "b": 0.5, "zz": math.inf}, {"a": 1, "b": 0.5, "zz": [1.0, {"y": math.nan}]},
        {"a": 1, "b": 0.5, "zz": "fine"}, {"b": 0.5}, {"a": 1, "c": None},
        {"a": 1, "c": {"d": 1}}, {"a": 1, "c": {"d": 1, "x": -math.inf}},
        {"a": 1, "c": {"d": 1, "e": 3}}, {"a": 1, "c": {"e": "x"}},
        {"a": 1, "f": [{"d": 1}, {"d": 2, "e": None}]}, {"a": 1, "f": [{"d": 1}, {"d": 10}]},
        {"a": 1, "f": [{"d": 1, "q": 2**70}]}, {"a": True}, [], None,
    ]
    for value in values:
        assert rule.ok(value) == _checked(rule, value), value
    assert sum(map(rule.ok, values)) >= 5  # some pass, so the check is not a refusal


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
