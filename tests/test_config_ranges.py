"""Config ranges: every field has a documented range, checked whenever a config is built."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from doraemon_replay.cli.main import main
from doraemon_replay.config import PRESETS, Config, apply_overrides, preset
from doraemon_replay.config.ranges import RANGES, field_values, markdown
from doraemon_replay.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = sorted((ROOT / "fixtures" / "golden").glob("*.mcap"))


def test_every_config_field_has_a_range_and_every_range_a_field():
    fields = set(field_values(Config()))
    assert fields - set(RANGES) == set(), "add these fields to doraemon_replay/config/ranges.py"
    assert set(RANGES) - fields == set(), "these ranges name no config field"


def test_the_defaults_and_every_preset_are_in_range():
    for name in PRESETS:
        preset(name)  # raises if a preset value is out of range
    for key, value in field_values(Config()).items():
        assert RANGES[key].holds(value), key


@pytest.mark.parametrize("override, field", [
    ("retrieval.top_k=-5", "retrieval.top_k"), ("stuck.window=0", "stuck.window"),
    ("sim.width=1", "sim.width"), ("aori.grid=0", "aori.grid"), ("sim.width=0", "sim.width"),
    ("sim.hfov_deg=0", "sim.hfov_deg"), ("proposer.rotation_bins=0", "proposer.rotation_bins"),
    ("retrieval.w_sem=1.5", "retrieval.w_sem"), ("vlm.top_p=0", "vlm.top_p"),
])
def test_an_out_of_range_set_is_a_usage_error_naming_the_field_and_range(
        override, field, tmp_path, capsys):
    with pytest.raises(ConfigError) as exc:
        apply_overrides(Config(), [override])
    assert field in str(exc.value) and "range" in str(exc.value)
    rng = RANGES[field].describe()
    assert rng in str(exc.value)
    out = tmp_path / "logs"
    assert main(["record", "--house-seed", "3", "--out", str(out), "--set", override]) == 2
    err = capsys.readouterr().err
    assert field in err and rng in err and "Traceback" not in err
    assert not list(out.glob("*")) if out.exists() else True  # nothing recorded
    assert main(["whatif", str(GOLDEN[0]), "--set", override]) == 2
    assert main(["sweep", str(GOLDEN[0]), "--grid", f"{override.replace('=', '=1,')}",
                 "--out", str(tmp_path / "s.parquet")]) == 2
    capsys.readouterr()


def test_a_stored_config_out_of_range_is_refused_too(tmp_path, capsys):
    stored = Config().to_dict()
    stored["aori"]["grid"] = 0.0
    with pytest.raises(ConfigError, match=r"aori\.grid"):
        Config.from_dict(stored)
    # In a log's metadata it is a bad record of that log: an input error (exit 3).
    from tests.log_surgery import load, write

    base = load(GOLDEN[0])
    meta = dict(base.metadata)
    meta["config"] = json.dumps(stored)
    log = write(base, tmp_path / "bad_config.mcap", {}, metadata=meta)
    assert main(["replay", str(log)]) == 3
    err = capsys.readouterr().err
    assert "aori.grid" in err and str(log) in err
    assert main(["doctor", str(log)]) == 1
    assert "aori.grid" in capsys.readouterr().out


def test_replace_keeps_checking():
    cfg = Config()
    with pytest.raises(ConfigError, match=r"stop\.consecutive_votes"):
        dataclasses.replace(cfg, stop=dataclasses.replace(cfg.stop, consecutive_votes=0))


def test_the_docs_page_is_the_table():
    assert (ROOT / "docs" / "config-ranges.md").read_text() == markdown()
