"""Strict schema versions: ``MAJOR.MINOR``, two integers, no newer than this toolkit reads.

Issue 30, finding 16: a ``schema_version`` of ``abc``, ``""``, ``NaN``, ``-1.0``,
``1.2.3``, ``1`` or ``1.99`` was read as if it were fine by every verb.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.log.doctor import check
from doraemon_replay.log.errors import NewerSchema, UnknownSchema
from doraemon_replay.log.reader import EpisodeLog
from doraemon_replay.log.schema import SCHEMA_VERSION, parse_version, version_problem
from tests.log_surgery import load, write

GOLDEN = sorted((Path(__file__).parent.parent / "fixtures" / "golden").glob("*.mcap"))[0]
BAD = ["abc", "", "NaN", "-1.0", "1.2.3", "1", "1.99", "2.0", " 1.2", "1.2\n", "01.2", "0.9",
       "1.0e0", "+1.2"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = load(GOLDEN)
    out = tmp_path_factory.mktemp("versions")
    made = {}
    for i, version in enumerate([*BAD, None]):
        meta = dict(base.metadata)
        if version is None:
            del meta["schema_version"]
        else:
            meta["schema_version"] = version
        made[str(version)] = write(base, out / f"v{i}.mcap", {}, meta)
    return made


def test_only_two_integers_parse():
    assert parse_version("1.2") == (1, 2) and parse_version("10.0") == (10, 0)
    for text in BAD[:-2]:
        if text not in ("1.99", "2.0", "0.9"):
            assert parse_version(text) is None, text
    assert version_problem(SCHEMA_VERSION) is None
    assert version_problem("1.0") is None and version_problem("1.1") is None


@pytest.mark.parametrize("version", [*BAD, "None"])
def test_every_verb_refuses_a_bad_version_by_name(logs, version, capsys):
    path = logs[version]
    expected = NewerSchema if version in ("1.99", "2.0") else UnknownSchema
    with pytest.raises(expected):
        EpisodeLog(path)
    with pytest.raises(expected):
        EpisodeLog(path, validate=False)
    assert check(path).exit_code == 3
    for argv in (["replay", str(path)], ["doctor", str(path)], ["eval", str(path)],
                 ["whatif", str(path), "--set", "retrieval.top_k=4"],
                 ["doctor", str(path), "--recover", str(path.with_suffix(".out.mcap"))]):
        capsys.readouterr()
        assert main(argv) == 3, argv
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        # doctor prints its verdict (a head line and the problem), eval the log it skipped and
        # then why it has no table; the others one line
        assert len(err) == (1 if argv[0] in ("replay", "whatif") or "--recover" in argv
                            else 2), (argv, err)
        assert any("schema" in ln for ln in err) and "Traceback" not in str(err), (argv, err)
        assert not path.with_suffix(".out.mcap").exists()


def test_older_known_versions_still_read(logs, tmp_path):
    base = load(GOLDEN)
    for version in ("1.0", "1.1", SCHEMA_VERSION):
        meta = {**base.metadata, "schema_version": version}
        path = write(base, tmp_path / f"ok{version}.mcap", {}, meta)
        EpisodeLog(path).close()
        assert check(path).exit_code == 0
