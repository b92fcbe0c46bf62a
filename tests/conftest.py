"""Shared test fixtures: small houses and environments at a reduced resolution, and each
compiled-kernel test run both ways."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from doraemon_replay.config import Config, apply_overrides
from doraemon_replay.numeric import compiled

SHARED = Path(__file__).resolve().parents[2] / "shared"


@pytest.fixture(scope="session")
def small_config() -> Config:
    return apply_overrides(Config(), ["sim.width=160", "sim.height=90"])


@pytest.fixture(scope="session")
def house3():
    from doraemon_replay.world.generator import generate_house

    return generate_house(3)


@pytest.fixture()
def env3(house3, small_config):
    from doraemon_replay.sim.env import NavEnv

    env = NavEnv(house3, small_config)
    yield env
    env.close()


@pytest.fixture(params=["compiled", "numpy"])
def kernels(request, monkeypatch):
    """Each test once with the compiled kernels and once with the numpy / OpenCV paths (the
    compiled run is skipped where the install built no extension; `.ci/run` requires it)."""
    if request.param == "compiled" and not compiled.BUILT:
        pytest.skip("_kernels.c was not built here (no C compiler at install)")
    monkeypatch.setattr(compiled, "ENABLED", request.param == "compiled")
    return request.param
