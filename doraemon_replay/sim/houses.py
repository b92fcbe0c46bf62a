"""Getting a compiled house from what a user names: a seed, or an MJCF file plus targets."""

from __future__ import annotations

from pathlib import Path

from doraemon_replay.config import Config
from doraemon_replay.errors import InputError
from doraemon_replay.sim.build import CompiledHouse, compile_house, load_mjcf
from doraemon_replay.world.generator import generate_house


def open_house(config: Config, *, house_seed: int | None = 0, mjcf: str | None = None,
               targets: str | None = None) -> CompiledHouse:
    """Generate and compile the house of ``house_seed``, or load the user's MJCF scene."""
    sim = config.sim
    if mjcf is not None:
        path = Path(mjcf)
        if not path.is_file():
            raise InputError(f"{path}: no such MJCF file")
        return load_mjcf(path, Path(targets) if targets else None, sim)
    if targets is not None:
        raise InputError("--targets goes with --mjcf")
    if house_seed is None:
        raise InputError("name a house: --house-seed S or --mjcf FILE --targets JSON")
    spec = generate_house(house_seed, agent_radius=sim.agent_radius,
                          clearance_margin=sim.clearance_margin,
                          grid_resolution=sim.grid_resolution,
                          viewpoint_radius=config.success.viewpoint_radius)
    return compile_house(spec, sim)
