"""Record validation: malformed content with valid CRCs is an input error (exit 3) naming the
log, the topic and the step in every reading verb; doctor lists every bad record; recovery
skips a bad chunk and keeps the intact steps after it."""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import pytest
from mcap.reader import SeekingReader

from doraemon_replay.cli.main import main
from doraemon_replay.log import schema as topics
from doraemon_replay.log.doctor import check, recover
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.validate import BadRecord
from tests.log_surgery import BaseLog, edit_first, load, write

SMALL = ["--set", "sim.width=160", "--set", "sim.height=90"]


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, BaseLog]:
    out = tmp_path_factory.mktemp("validate-base")
    assert main(["record", "--house-seed", "3", "--episodes", "1", "--max-steps", "4",
                 "--out", str(out), *SMALL]) == 0
    [log] = list(out.glob("*.mcap"))
    return log, load(log)


def _set(path: tuple[str, ...], value: object):
    def edit(record: dict) -> dict:
        node = record
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        return record
    return edit


CASES = {
    "nan_pose": (topics.STEP, 1, _set(("pose", "x"), math.nan), "pose.x", "step 1"),
    "inf_pose": (topics.STEP, 1, _set(("pose", "yaw"), -math.inf), "pose.yaw", "step 1"),
    "null_pose": (topics.STEP, 2, _set(("pose",), None), "pose", "step 2"),
    "array_step": (topics.STEP, 1, lambda r: [r], "expected `object`", topics.STEP),
    "huge_step": (topics.STEP, 1, _set(("step",), 2**70), "step", topics.STEP),
    "bad_base64": (topics.EMBEDDING, 0, _set(("data_b64",), "!!not base64!!"), "data_b64",
                   topics.EMBEDDING),
    "short_embedding": (topics.EMBEDDING, 0, _set(("data_b64",), base64.b64encode(b"1234")
                                                   .decode()), "dim", topics.EMBEDDING),
    "vlm_tokens": (topics.VLM, 0, _set(("tokens",), None), "tokens", topics.VLM),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_bad_record_is_one_input_error_in_every_reading_verb(base, tmp_path, capsys, case):
    _, b = base
    topic, nth, edit, field, where = CASES[case]
    log = edit_first(b, tmp_path / f"{case}.mcap", topic, edit, nth)
    with EpisodeLog(log) as opened, pytest.raises(BadRecord) as exc:
        list(opened.messages())
    assert str(log) in str(exc.value) and topic in str(exc.value) and field in str(exc.value)
    readers = [["replay", str(log)], *([["eval", str(log)]] if topic != topics.EMBEDDING else [])]
    for argv in (*readers,
                 # the viewer, like eval, never reads the embeddings
                 *([["view", str(log), "--save", str(tmp_path / f"{case}.rrd")]]
                   if topic != topics.EMBEDDING else []),
                 ["whatif", str(log), "--set", "stuck.window=5"],
                 *([["cache", "export", str(log), "--out", str(tmp_path / f"{case}.jsonl")]]
                   if topic == topics.VLM else [])):
        code = main(argv)
        out, err = capsys.readouterr()
        assert code == 3, (argv, out, err)
        assert "Traceback" not in err and "internal error" not in err
        assert str(log) in err and where in err, (argv, err)
    assert main(["doctor", str(log)]) == 1
    out = capsys.readouterr().out
    assert "DAMAGED" in out and "bad record" in out and where in out


def test_doctor_lists_every_bad_record_and_the_metadata(base, tmp_path, capsys):
    _, b = base
    steps = [i for i in b.json_index if b.topic(i) == topics.STEP]
    changed = {}
    for n, i in enumerate(steps[:3]):
        record = json.loads(b.messages[i].data)
        record["moved"] = -1.0 if n % 2 else "far"
        changed[i] = json.dumps(record).encode()
    meta = dict(b.metadata)
    meta["seeds"] = json.dumps({"episode_seed": "many", "house_seed": 3})
    log = write(b, tmp_path / "several.mcap", changed, metadata=meta)
    v = check(log)
    assert v.status == "damaged"
    bad = [p for p in v.problems if p.startswith("bad record")]
    assert [p.split(":")[0] for p in bad] == [f"bad record on {topics.STEP} at step {k}"
                                             for k in range(3)]
    assert any(p.startswith("bad metadata seeds.episode_seed") for p in v.problems)
    assert main(["replay", str(log)]) == 3
    assert "seeds.episode_seed" in capsys.readouterr().err


def test_a_healthy_log_and_the_frozen_golden_logs_pass_validation(base):
    log, _ = base
    assert check(log).status == "healthy"
    root = Path(__file__).resolve().parents[1] / "fixtures"
    for golden in [*sorted((root / "golden").glob("*.mcap")),
                   *sorted((root / "golden-1.0").glob("*.mcap"))]:
        assert check(golden).status == "healthy", golden


def _corrupt_chunk(src: Path, dst: Path, which: int) -> int:
    """Copy ``src`` with one byte flipped inside chunk ``which``; the number of chunks."""
    data = bytearray(src.read_bytes())
    with src.open("rb") as fh:
        chunks = sorted(SeekingReader(fh).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    c = chunks[which]
    data[c.chunk_start_offset + c.chunk_length - 20] ^= 0xFF
    dst.write_bytes(bytes(data))
    return len(chunks)


def test_recover_skips_a_bad_chunk_and_keeps_the_steps_after_it(base, tmp_path, capsys):
    log, _ = base
    with EpisodeLog(log) as opened:
        logged = [s.step for s in opened.steps()]
    # Chunk 0 holds metadata and the scene, then one chunk per step: damage step 1's.
    bad = tmp_path / "bad.mcap"
    _corrupt_chunk(log, bad, 2)
    assert main(["replay", str(bad)]) == 3
    assert "--recover" in capsys.readouterr().err
    v = check(bad)
    assert v.status == "damaged"
    out = tmp_path / "deeper" / "salvaged.mcap"  # a missing folder is created
    steps, lacks = recover(bad, out)
    with EpisodeLog(out) as opened:
        kept = [s.step for s in opened.steps()]
        assert opened.episode() is not None
    assert steps == len(kept) == len(logged) - 1 and kept[-1] == logged[-1]
    assert any("damaged chunk" in x for x in lacks)
    assert check(out).status == "healthy"


def test_doctor_counts_the_salvageable_steps_of_a_truncated_log(base, tmp_path, capsys):
    log, _ = base
    data = log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    v = check(cut)
    assert v.status == "damaged" and v.steps >= 2
    assert f"{v.steps} steps can be salvaged" in " ".join(v.notes)
    assert f"({v.steps} steps)" in v.lines()[0]
    steps, _ = recover(cut, tmp_path / "salvaged.mcap")
    assert steps == v.steps


def test_doctor_on_a_pipe_that_closes_early_exits_with_its_verdict(base, tmp_path):
    import subprocess
    import sys

    log, _ = base
    root = Path(__file__).resolve().parents[1]
    cmd = (f"{sys.executable} -m doraemon_replay.cli.main doctor {' '.join([str(log)] * 300)}"
           " | head -c 10 > /dev/null; echo ${PIPESTATUS[0]}")
    res = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, cwd=root,
                         timeout=300)
    assert res.stdout.strip() == "0" and "BrokenPipe" not in res.stderr, res.stderr
