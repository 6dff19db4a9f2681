import numpy as np
import pytest

from map_sim.backends.highway import HighwayBackend, highway_config
from map_sim.observe.map_mask import MAP_LAYERS, map_layer_geometries
from map_sim.scenarios import get_scenario
from map_sim.types import COMMAND_FORWARD, COMMAND_LEFT, COMMAND_RIGHT, Control


def test_highway_config_key_by_key():
    spec = get_scenario("intersection-v1")
    cfg = highway_config(spec, 10, 3, "o1")
    assert cfg["action"] == {"type": "ContinuousAction", "longitudinal": True, "lateral": True}
    assert cfg["observation"] == {"type": "Kinematics", "vehicles_count": 1}
    assert cfg["simulation_frequency"] == 10 and cfg["policy_frequency"] == 10
    assert cfg["duration"] == spec.duration_s and cfg["offroad_terminal"] is False
    assert cfg["destination"] == "o1" and "layout" not in cfg
    assert highway_config(get_scenario("highway"), 10, 3, "1")["vehicles_count"] == 30
    generated = highway_config(get_scenario("intersection-v2"), 10, 200001, "o3")
    assert generated["layout"].map_id == 2001 and generated["destination"] == "o3"
    with pytest.raises(ValueError, match="sim_hz"):
        highway_config(spec, 7.5, 3, "o1")


@pytest.fixture(scope="module")
def backend():
    b = HighwayBackend()
    yield b
    b.close()


def test_reset_gives_a_map_a_route_and_a_snapshot(backend):
    spec = get_scenario("intersection-v1")
    ctx, world = backend.reset(spec, 3, 10)
    assert ctx.scenario_id == "intersection-v1" and ctx.sim_dt == pytest.approx(0.1)
    geoms = map_layer_geometries(ctx.road_map)
    assert list(geoms) == list(MAP_LAYERS)
    assert geoms["drivable"].area > 1000 and not geoms["divider"].is_empty and geoms["crosswalk"].is_empty
    assert ctx.road_map.drivable.contains(__import__("shapely").Point(world.ego.x, world.ego.y))
    assert ctx.route.length > 50 and ctx.route.s[0] == 0.0
    assert world.agents.valid.any() and (world.agents.ids[world.agents.valid] >= 0).all()


def test_destination_by_seed_covers_all_three_turns(backend):
    spec = get_scenario("intersection-v1")
    commands = {backend.reset(spec, s, 10)[0].route.command for s in range(12)}
    assert commands == {COMMAND_LEFT, COMMAND_RIGHT, COMMAND_FORWARD}


def test_same_seed_same_world(backend):
    spec = get_scenario("intersection-v1")

    def roll(seed):
        _, w = backend.reset(spec, seed, 10)
        for _ in range(20):
            w = backend.step(Control(0.5, 0.02))
        return w

    a, b = roll(5), roll(5)
    assert (a.ego.x, a.ego.y, a.ego.heading) == (b.ego.x, b.ego.y, b.ego.heading)
    assert np.array_equal(a.agents.xy, b.agents.xy) and np.array_equal(a.agents.ids, b.agents.ids)


def test_agent_slots_are_stable(backend):
    _, w0 = backend.reset(get_scenario("highway"), 1, 10)
    w1 = backend.step(Control(0.0, 0.0))
    both = w0.agents.valid & w1.agents.valid
    assert both.any() and np.array_equal(w0.agents.ids[both], w1.agents.ids[both])


def test_control_drives_the_ego(backend):
    _, w0 = backend.reset(get_scenario("merge"), 0, 10)
    w = w0
    for _ in range(10):
        w = backend.step(Control(-3.0, 0.0))
    assert w.ego.speed == pytest.approx(w0.ego.speed - 3.0, abs=1e-6)
    assert w.time == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["roundabout", "merge", "highway"])
def test_other_scenarios_reset_and_step(backend, name):
    # roundabout/merge raise in their reward code under ContinuousAction unless quietened.
    ctx, w = backend.reset(get_scenario(name), 0, 10)
    w = backend.step(Control(0.0, 0.0))
    assert ctx.road_map.drivable.geom_type == "Polygon"  # lane joints closed into one surface
    assert w.step == 1


def test_lane_successors_continue_where_the_lane_ends(backend):
    """Successors start at the node the lane ends at, within a metre of its end; the route's
    consecutive lanes are linked that way."""
    ctx, _ = backend.reset(get_scenario("intersection-v1"), 3, 10)
    lanes = {lane.id: lane for lane in ctx.road_map.lanes}
    linked = 0
    for lane in lanes.values():
        for nxt in lane.successors:
            assert nxt.split("->")[0] == lane.id.split(":")[0].split("->")[1]
            assert np.linalg.norm(lanes[nxt].centreline[0] - lane.centreline[-1]) < 1.0
            linked += 1
    assert linked > 10
    route = [i for i in ctx.route.lane_ids if i in lanes]
    assert all(b in lanes[a].successors for a, b in zip(route, route[1:]))


def _roundabout_track(backend, steps: int = 30) -> np.ndarray:
    """Agent positions (steps, A, 2) over the first seconds of one roundabout episode."""
    backend.reset(get_scenario("roundabout-v1"), 4, 10)
    return np.stack([backend.step(Control(0.0, 0.0)).agents.xy for _ in range(steps)])


def test_an_intersection_episode_leaves_later_episodes_of_other_scenes_unchanged():
    # highway-env's IntersectionEnv sets IDM parameters on its traffic's class at reset; they
    # once leaked into every later roundabout of the process (outcome depended on job order).
    from highway_env.vehicle.behavior import IDMVehicle

    defaults = (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN)
    fresh_backend = HighwayBackend()
    try:
        fresh = _roundabout_track(fresh_backend)
        fresh_backend.reset(get_scenario("intersection-v2"), 100000, 10)
        assert (IDMVehicle.DISTANCE_WANTED, IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN) == defaults
        np.testing.assert_array_equal(_roundabout_track(fresh_backend), fresh)
    finally:
        fresh_backend.close()


def test_backends_come_from_the_registry_and_an_unknown_one_is_named():
    import dataclasses

    from map_sim.backends import make_backend

    assert type(make_backend(get_scenario("intersection-v2"))).__name__ == "HighwayBackend"
    assert type(make_backend(get_scenario("sumo-intersection-v1"))).__name__ == "SumoBackend"
    bad = dataclasses.replace(get_scenario("intersection-v2"), backend="carla")
    with pytest.raises(ValueError, match=r"scenario intersection-v2: unknown backend 'carla'; valid: highway, replay, sumo"):
        make_backend(bad)
