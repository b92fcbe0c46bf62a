"""Fuzz: mutated JSON records in a log whose CRCs are valid, through replay, eval and doctor.

Hypothesis (derandomised, no deadline) mutates the JSON records (and the JSON
fields of the metadata) of a small valid log (types, nulls, NaN and infinities, huge numbers, wrong shapes,
deleted keys, corrupt base64), writes a log with valid CRCs and runs the
reading verbs in this process through ``main(argv)``. Every exit code must
come from the documented table (never 70), no traceback may be printed, the
validator rejects whatever breaks the documented JSON schema, and doctor
never calls a log healthy when a mutation broke a record's schema.
"""

from __future__ import annotations

import copy
import json
import math
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from doraemon_replay.cli.main import main
from doraemon_replay.log.records import JSON_SCHEMAS
from doraemon_replay.log.validate import metadata_problems, problem
from tests.log_surgery import BaseLog, load, write

EXAMPLES = 500
TABLE = {0, 1, 2, 3, 4, 130}
SMALL = ["--set", "sim.width=160", "--set", "sim.height=90"]
META_FIELDS = ("config", "house", "episode", "task", "seeds", "vlm", "camera", "ablation")

REPLACEMENTS: list[Any] = [
    None, math.nan, math.inf, -math.inf, 2**70, -(2**70), -1, 0, 1e308, -1e308, 0.5, True,
    "", "x", "!!not base64!!", [], [1, 2], [[0.0]], {}, {"x": 1}, [None], 10**9 + 7,
]


@pytest.fixture(scope="module")
def base_log(tmp_path_factory: pytest.TempPathFactory) -> BaseLog:
    out = tmp_path_factory.mktemp("fuzz-base")
    assert main(["record", "--house-seed", "3", "--episodes", "1", "--max-steps", "3",
                 "--out", str(out), *SMALL]) == 0
    [log] = list(out.glob("*.mcap"))
    assert main(["replay", str(log)]) == 0
    return load(log)


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every path into a JSON value (the value itself included)."""
    out = [prefix]
    if isinstance(value, dict):
        for k in sorted(value):
            out += _paths(value[k], (*prefix, k))
    elif isinstance(value, list):
        for i, x in enumerate(value[:6]):
            out += _paths(x, (*prefix, i))
    return out


def _mutate(record: Any, path: tuple[Any, ...], how: str, new: Any) -> Any:
    if not path:
        return [record] if how == "wrap" else new
    root = copy.deepcopy(record)
    parent = root
    for key in path[:-1]:
        parent = parent[key]
    last = path[-1]
    if how == "delete":
        del parent[last]
    elif how == "wrap":
        parent[last] = [parent[last]]
    else:
        parent[last] = new
    return root


mutation = st.tuples(st.integers(min_value=0), st.integers(min_value=0),
                     st.sampled_from(["replace", "replace", "replace", "delete", "wrap"]),
                     st.sampled_from(REPLACEMENTS))


_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


def documented_violation(schema: dict[str, Any], value: Any) -> bool:
    """Whether ``value`` breaks the documented JSON schema (log/schema.py, docs/log-format.md):
    the subset those schemas use (type, enum, const, anyOf, properties, required)."""
    if "anyOf" in schema:
        return all(documented_violation(s, value) for s in schema["anyOf"])
    if "enum" in schema and value not in schema["enum"]:
        return True
    if "const" in schema and value != schema["const"]:
        return True
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else kinds
        ok = False
        for kind in kinds:
            if kind == "integer":
                ok |= isinstance(value, int) and not isinstance(value, bool)
            elif kind == "number":
                ok |= isinstance(value, int | float) and not isinstance(value, bool)
            else:
                ok |= isinstance(value, _TYPES[kind])
        if not ok:
            return True
    if isinstance(value, dict):
        if any(k not in value for k in schema.get("required", [])):
            return True
        return any(documented_violation(sub, value[k])
                   for k, sub in schema.get("properties", {}).items() if k in value)
    return False


def _run(argv: list[str], capsys: pytest.CaptureFixture[str], what: list[str]) -> tuple[int, str]:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code in TABLE, f"{argv[0]} exited {code} after {what}: {err.strip()[-400:]}"
    assert "Traceback" not in err and "Traceback" not in out, err
    return code, out + err


@settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                 HealthCheck.data_too_large])
@given(mutations=st.lists(mutation, min_size=1, max_size=2))
def test_mutated_records_never_crash_and_doctor_never_calls_them_healthy(
        base_log: BaseLog, tmp_path_factory: pytest.TempPathFactory,
        capsys: pytest.CaptureFixture[str], mutations: list[tuple[int, int, str, Any]]) -> None:
    topic_of = {cid: ch.topic for cid, ch in base_log.channels.items()}
    changed: dict[int, bytes] = {}
    records: dict[int, Any] = {}
    metadata = dict(base_log.metadata)
    fields = [k for k in META_FIELDS if k in metadata]
    done = []
    for which, where, how, new in mutations:
        pick = which % (len(base_log.json_index) + len(fields))
        if pick >= len(base_log.json_index):  # a field of the doraemon.episode metadata
            key = fields[pick - len(base_log.json_index)]
            value = json.loads(metadata[key])
            paths = _paths(value)
            path = paths[where % len(paths)]
            metadata[key] = json.dumps(_mutate(value, path, how, new), allow_nan=True)
            done.append(f"metadata {key} {'.'.join(map(str, path))} {how} {new!r}"[:200])
            continue
        i = base_log.json_index[pick]
        record = records.get(i, json.loads(base_log.messages[i].data))
        paths = _paths(record)
        path = paths[where % len(paths)]
        records[i] = _mutate(record, path, how, new)
        changed[i] = json.dumps(records[i], allow_nan=True).encode()
        done.append(f"{topic_of[base_log.messages[i].channel_id]}#{i} {'.'.join(map(str, path))}"
                    f" {how} {new!r}"[:200])
    broken = [i for i, r in records.items()
              if problem(topic_of[base_log.messages[i].channel_id], r) is not None]
    for i, r in records.items():  # the validator is at least as strict as the documented schema
        topic = topic_of[base_log.messages[i].channel_id]
        if documented_violation(JSON_SCHEMAS[topic], r):
            assert i in broken, (done, "breaks the documented schema but passes validation")
    decoded = {k: json.loads(v) if k in fields else v for k, v in metadata.items()}
    if metadata_problems(decoded):
        broken.append(-1)
    log = tmp_path_factory.mktemp("fuzz") / "mutated.mcap"
    write(base_log, log, changed, metadata=metadata)

    code, text = _run(["doctor", str(log)], capsys, done)
    if broken:
        assert code != 0 and "healthy" not in text.split("\n")[0], (done, text)
    _run(["replay", str(log)], capsys, done)
    _run(["eval", str(log)], capsys, done)
