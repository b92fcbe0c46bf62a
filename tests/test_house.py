"""Generated houses: valid, reachable, deterministic, and refused cleanly when bad."""

from __future__ import annotations

import numpy as np
import pytest

from doraemon_replay.errors import HouseError, InputError
from doraemon_replay.types import OBJECTNAV_CATEGORIES
from doraemon_replay.world.generator import generate_house
from doraemon_replay.world.geometry import Obstacles2D
from doraemon_replay.world.navgrid import NavGrid, viewpoint_mask
from doraemon_replay.world.parts import house_parts
from doraemon_replay.world.spec import HouseSpec

SEEDS = list(range(12))


@pytest.mark.parametrize("seed", SEEDS)
def test_house_is_valid(seed):
    spec = generate_house(seed)
    assert 3 <= len(spec.rooms) <= 8
    assert len({o.id for o in spec.objects}) == len(spec.objects)
    obstacles = Obstacles2D.from_parts(house_parts(spec))
    grid = NavGrid(obstacles, spec.bounds, radius=0.17, margin=0.01, resolution=0.05)
    for room in spec.rooms:  # every room holds navigable floor of the one main component
        j0, i0 = grid.cell_of(room.x0 + 0.1, room.y0 + 0.1)
        j1, i1 = grid.cell_of(room.x1 - 0.1, room.y1 - 0.1)
        assert np.any(grid.labels[j0:j1 + 1, i0:i1 + 1] == grid.main_label), room
    targets = [o for o in spec.objects if o.category in OBJECTNAV_CATEGORIES]
    assert len({o.category for o in targets}) >= 2
    for obj in targets:  # every target has a goal viewpoint
        assert viewpoint_mask(grid, obstacles, obj.id).any(), obj
    for obj in spec.objects:  # objects sit inside their room
        room = next(r for r in spec.rooms if r.id == obj.room)
        assert room.contains(obj.x, obj.y)


def test_priors_put_things_where_they_belong():
    for seed in range(20):
        spec = generate_house(seed)
        rooms = {r.id: r.type for r in spec.rooms}
        for obj in spec.objects:
            if obj.category == "toilet":
                assert rooms[obj.room] == "bathroom"
            if obj.category == "bed":
                assert rooms[obj.room] == "bedroom"
            if obj.category == "sofa":
                assert rooms[obj.room] == "living_room"


def test_same_seed_same_spec_bytes_and_round_trip():
    a, b = generate_house(5), generate_house(5)
    assert a.to_json() == b.to_json()
    assert HouseSpec.from_json(a.to_json()) == a
    assert generate_house(6).to_json() != a.to_json()


@pytest.mark.parametrize("seed", [-1, "3", 1.5, True])
def test_bad_seed_is_refused(seed):
    with pytest.raises(HouseError):
        generate_house(seed)


def test_unknown_object_id_and_bad_spec():
    spec = generate_house(1)
    with pytest.raises(InputError, match="unknown object id 999"):
        spec.object(999)
    with pytest.raises(InputError):
        HouseSpec.from_json("{}")
    with pytest.raises(InputError):
        HouseSpec.from_json("not json")
    newer = spec.to_dict() | {"version": 99}
    with pytest.raises(InputError, match="newer"):
        HouseSpec.from_dict(newer)


def test_mujoco_compile_is_deterministic_and_matches_2d_geometry(small_config):
    import mujoco

    from doraemon_replay.sim.build import compile_house, model_parts

    spec = generate_house(2)
    a = compile_house(spec, small_config.sim)
    b = compile_house(spec, small_config.sim)
    assert a.model.ngeom == b.model.ngeom
    for name in ("geom_type", "geom_size", "geom_pos", "geom_quat", "geom_rgba"):
        assert np.array_equal(getattr(a.model, name), getattr(b.model, name)), name
    # The footprints the motion code uses equal those read back from the compiled model.
    data = mujoco.MjData(a.model)
    mujoco.mj_kinematics(a.model, data)
    agent = mujoco.mj_name2id(a.model, mujoco.mjtObj.mjOBJ_BODY, "agent")
    from_model = Obstacles2D.from_parts(model_parts(a.model, data, a.geom_owner, skip_body=agent))
    assert np.allclose(from_model.boxes[:, :4], a.obstacles.boxes[:, :4], atol=1e-9)
    assert np.allclose(np.cos(from_model.boxes[:, 4] - a.obstacles.boxes[:, 4]) ** 2, 1.0)
    assert np.allclose(from_model.discs, a.obstacles.discs)
    assert np.array_equal(from_model.box_owner, a.obstacles.box_owner)
