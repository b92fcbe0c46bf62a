"""doctor on damage it must word right, and --recover that publishes only what doctor accepts
(issue 30, findings 14 and 20)."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.doctor import check
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.schema import SCENE

GOLDEN = sorted((Path(__file__).parent.parent / "fixtures" / "golden").glob("*.mcap"))[0]


def _flip(data: bytes, at: int) -> bytes:
    return data[:at] + bytes([data[at] ^ 0x01]) + data[at + 1:]


def _metadata_span(data: bytes) -> tuple[int, int]:
    """Where the doraemon.episode metadata record's content lies in the file."""
    name = data.index(b"doraemon.episode")
    start = name - 4 - 8  # its name's length prefix, then the record's length
    (length,) = struct.unpack_from("<Q", data, start)
    return name, start + 8 + length


def test_recover_of_flipped_metadata_bytes_writes_only_what_doctor_accepts(tmp_path, capsys):
    data = GOLDEN.read_bytes()
    lo, hi = _metadata_span(data)
    # The metadata's JSON texts, schema version and lengths, 28 positions across them.
    positions = sorted({lo + (hi - lo) * k // 28 for k in range(28)})
    written = 0
    for i, at in enumerate(positions):
        bad = tmp_path / f"flip{i}.mcap"
        bad.write_bytes(_flip(data, at))
        out = tmp_path / f"flip{i}.recovered.mcap"
        capsys.readouterr()
        code = main(["doctor", str(bad), "--recover", str(out)])
        err = capsys.readouterr().err
        assert code in (0, 3), (at, code, err)
        if code == 0:
            written += 1
            verdict = check(out)
            assert verdict.status == "healthy", (at, verdict.lines())
            with EpisodeLog(out) as log:
                assert sum(1 for _ in log.steps()) == verdict.steps > 0
        else:
            assert not out.exists() and len(err.strip().splitlines()) == 1, (at, err)
        assert bad.read_bytes() == _flip(data, at)  # the input is never touched
    assert written >= len(positions) // 2


def _scene_chunk_damaged(tmp_path: Path) -> Path:
    with EpisodeLog(GOLDEN) as log:
        summary = log.summary
        [index] = [c for c in summary.chunk_indexes
                   if SCENE in {summary.channels[i].topic for i in c.message_index_offsets}]
    data = GOLDEN.read_bytes()
    path = tmp_path / "scene.mcap"
    path.write_bytes(_flip(data, index.chunk_start_offset + index.chunk_length - 40))
    return path


def test_damage_to_the_scene_only_is_named_as_that(tmp_path, capsys):
    path = _scene_chunk_damaged(tmp_path)
    verdict = check(path)
    text = "\n".join(verdict.lines())
    assert verdict.status == "damaged" and verdict.steps == 6, text
    assert "only optional topics (/log, /scene)" in text and "did not finish" not in text
    assert main(["replay", str(path)]) == 0  # what doctor says: replay reads every step
    out = tmp_path / "clean.mcap"
    assert main(["doctor", str(path), "--recover", str(out)]) == 0
    assert check(out).status == "healthy" and check(out).steps == 6


def test_a_bag_metadata_yaml_error_is_one_line(tmp_path, capsys):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  a: [1, 2\n  b: {\n")
    (bag / "bag_0.mcap").write_bytes(b"")
    capsys.readouterr()
    assert main(["import-ros2", str(bag), "--out", str(tmp_path / "o.mcap")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "metadata.yaml" in err[0] and "line" in err[0], err


@pytest.mark.parametrize("form", ["directory", "binary"])
def test_a_bag_metadata_yaml_that_is_no_text_file_is_exit_3(tmp_path, capsys, form):
    bag = tmp_path / "bag"
    bag.mkdir()
    if form == "directory":
        (bag / "metadata.yaml").mkdir()
    else:
        (bag / "metadata.yaml").write_bytes(b"\xff\xfe\x00garbage")
    capsys.readouterr()
    assert main(["import-ros2", str(bag), "--out", str(tmp_path / "o.mcap")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "metadata.yaml" in err[0], err
