import numpy as np
import pytest
import shapely

from map_sim.backends.highway import HighwayBackend, highway_config
from map_sim.observe.map_mask import MAP_LAYERS, map_layer_geometries
from map_sim.scenarios import get_scenario
from map_sim.types import COMMAND_FORWARD, COMMAND_LEFT, COMMAND_RIGHT, Control
from policies.baselines.prediction import LaneGraph, predict_boxes
from tests.builders import agents_at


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
    assert ctx.road_map.drivable.contains(shapely.Point(world.ego.x, world.ego.y))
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


@pytest.mark.parametrize("name", ["roundabout-v1", "roundabout-v2"])
def test_lane_successors_include_highway_envs_lane_switch(backend, name):
    """Every lane highway-env moves a car to at a node (``RoadNetwork.next_lane`` with that
    road as its route) is a successor: a car on a ring's inner lane leaves by the exit lane,
    across the outer one (no lane end meets that exit's start)."""
    ctx, _ = backend.reset(get_scenario(name), 100124, 10)
    network = backend._env.unwrapped.road.network
    lanes = {lane.id: lane for lane in ctx.road_map.lanes}
    checked = 0
    for lane_id, lane in lanes.items():
        a, rest = lane_id.split("->")
        b, k = rest.split(":")
        for c in network.graph.get(b, {}):
            here = network.get_lane((a, b, int(k)))
            nxt = network.next_lane((a, b, int(k)), route=[(b, c, None)], position=here.position(here.length, 0))
            nxt_id = f"{nxt[0]}->{nxt[1]}:{nxt[2]}"
            if nxt_id in lanes and np.linalg.norm(lanes[nxt_id].centreline[0] - lane.centreline[-1]) < 8.0:
                assert nxt_id in lane.successors, (lane_id, nxt_id)
                checked += 1
    assert checked > 20
    inner = [i for i in lanes if i.endswith(":0") and i.split("->")[1].split(":")[0] in ("ex", "nx", "wx", "sx")]
    assert inner and all(any("xs:" in s for s in lanes[i].successors) for i in inner)


def test_generated_intersection_lanes_continue_only_end_to_start(backend):
    """Generated-junction traffic is placed in its turn's lane, so no lane switch is a successor."""
    ctx, _ = backend.reset(get_scenario("intersection-v2"), 100012, 10)
    lanes = {lane.id: lane for lane in ctx.road_map.lanes}
    pairs = [(lane, lanes[n]) for lane in lanes.values() for n in lane.successors]
    assert len(pairs) > 20
    assert all(np.linalg.norm(n.centreline[0] - lane.centreline[-1]) < 1.0 for lane, n in pairs)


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


def test_an_inner_ring_car_is_predicted_leaving_across_the_outer_lane(backend):
    """The expert's prediction follows the switch: a car on the inner ring lane near an exit
    has a hypothesis that ends on the exit lane (it had none, and three dev roundabouts ended
    with the ego's front in the side of such a car)."""
    ctx, _ = backend.reset(get_scenario("roundabout-v1"), 0, 10)
    road_map = ctx.road_map
    lanes = {lane.id: lane for lane in road_map.lanes}
    inner, exit_lane = lanes["se->ex:0"], lanes["ex->exs:0"]
    start, ahead = inner.centreline[-6], inner.centreline[-5]
    heading = float(np.arctan2(*(ahead - start)[::-1]))
    agents = agents_at(4, [(0, 7, start[0], start[1], heading, 6.0)])
    boxes, owner = predict_boxes(road_map, LaneGraph.from_map(road_map), agents, np.arange(1, 31) * 0.1, 0.0)
    centres = boxes[-1].mean(1)  # (M, 2): each hypothesis 3 s on
    on_exit = shapely.contains_xy(exit_lane.polygon, centres[:, 0], centres[:, 1])
    assert (owner == 0).all() and on_exit.any() and not on_exit.all()
