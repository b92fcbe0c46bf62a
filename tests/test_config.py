from __future__ import annotations

import pytest

from doraemon_replay.config import (
    STANDIN_PROFILES,
    Config,
    all_keys,
    apply_overrides,
    get_value,
    preset,
    standin_label,
)
from doraemon_replay.errors import EXIT_USAGE, ConfigError


def test_paper_is_default_and_presets_differ():
    paper, code = preset("paper"), preset("authors_code")
    assert paper == Config()
    assert (paper.retrieval.w_sem, paper.retrieval.w_time) == (0.45, 0.05)
    assert (code.retrieval.w_sem, code.retrieval.w_time) == (0.35, 0.15)
    assert code.stuck.rule == "rolling_mean" and paper.stuck.rule == "consecutive"
    assert paper.hash() != code.hash()


def test_weights_of_each_preset_sum_to_one():
    for name in ("paper", "authors_code"):
        r = preset(name).retrieval
        assert r.w_sem + r.w_spa + r.w_key + r.w_time == pytest.approx(1.0)


def test_dotted_override_sets_typed_values():
    cfg = apply_overrides(Config(), ["retrieval.top_k=12", "sim.slide=false",
                                     "stuck.score_threshold=5.5", "retrieval.spatial_form=inverse"])
    assert cfg.retrieval.top_k == 12 and isinstance(cfg.retrieval.top_k, int)
    assert cfg.sim.slide is False
    assert cfg.stuck.score_threshold == 5.5
    assert cfg.retrieval.spatial_form == "inverse"
    assert Config().retrieval.top_k == 8  # the original is untouched


def test_unknown_key_names_the_nearest_keys():
    with pytest.raises(ConfigError) as exc:
        apply_overrides(Config(), ["retrieval.topk=12"])
    assert "retrieval.top_k" in str(exc.value)
    assert exc.value.exit_code == EXIT_USAGE


@pytest.mark.parametrize("item", ["retrieval.top_k=twelve", "retrieval.top_k=1.5",
                                  "sim.slide=maybe", "stuck.window=", "retrieval.w_sem=nan",
                                  "retrieval.spatial_form=linear", "novalue"])
def test_bad_values_are_refused(item):
    with pytest.raises(ConfigError):
        apply_overrides(Config(), [item])


def test_round_trip_and_stable_hash():
    cfg = apply_overrides(preset("authors_code"), ["retrieval.top_k=3"])
    again = Config.from_dict(cfg.to_dict())
    assert again == cfg and again.hash() == cfg.hash()
    assert cfg.hash() == apply_overrides(preset("authors_code"), ["retrieval.top_k=3"]).hash()


def test_every_key_is_overridable_with_its_own_value():
    cfg = Config()
    for key in all_keys(cfg):
        value = get_value(cfg, key)
        assert apply_overrides(cfg, [f"{key}={value}"]) == cfg, key


def test_nested_standin_section_in_set_files_and_validation():
    cfg = apply_overrides(Config(), ["vlm.standin.profile=noisy"])
    assert cfg.vlm.standin.profile == "noisy"
    assert cfg.vlm.standin.wrong_arrow_rate == STANDIN_PROFILES["noisy"]["wrong_arrow_rate"] > 0
    assert standin_label(cfg.vlm) == "noisy"
    assert Config.from_dict(cfg.to_dict()) == cfg  # a stored (config file) form round-trips
    tweaked = apply_overrides(cfg, ["vlm.standin.malformed_rate=0.5"])
    assert tweaked.vlm.standin.profile == "custom"
    assert standin_label(tweaked.vlm).startswith("custom-")
    with pytest.raises(ConfigError) as exc:
        apply_overrides(Config(), ["vlm.standin.profil=noisy"])
    assert "vlm.standin.profile" in str(exc.value)
    with pytest.raises(ConfigError):
        apply_overrides(Config(), ["vlm.standin.profile=great"])
    assert "vlm.standin.profile" in all_keys()
