"""Rebuilding a stored config (every log's metadata holds one): each value of its own type
comes back as it is, any other goes through the conversions and their errors."""

from __future__ import annotations

import math

import pytest

from doraemon_replay.config import PRESETS, Config, preset
from doraemon_replay.errors import ConfigError


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_round_trips_with_its_types(name: str) -> None:
    cfg = preset(name)
    again = Config.from_dict(cfg.to_dict())
    assert again == cfg and again.to_json() == cfg.to_json()
    assert again.hash() == cfg.hash()


def test_stored_values_of_another_type_are_converted_or_refused() -> None:
    stored = Config().to_dict()
    stored["retrieval"]["w_sem"] = 1  # an int for a float field: a float
    cfg = Config.from_dict(stored)
    assert type(cfg.retrieval.w_sem) is float and cfg.retrieval.w_sem == 1.0
    for bad, word in [(True, "finite float"), (math.nan, "finite float"), ("x", "finite float")]:
        stored["retrieval"]["w_sem"] = bad
        with pytest.raises(ConfigError, match=word):
            Config.from_dict(stored)
    stored = Config().to_dict()
    stored["retrieval"]["top_k"] = True  # a bool is not an int
    with pytest.raises(ConfigError, match="finite int"):
        Config.from_dict(stored)
    stored["retrieval"]["top_k"] = 10**5000  # past str's digit limit, as before: ValueError
    with pytest.raises(ValueError, match="digits"):
        Config.from_dict(stored)
