"""Right of way on generated junctions: a car inside the junction clears it, never yields."""

import numpy as np
import pytest
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.behavior import IDMVehicle

from map_sim.backends.highway_networks import CommittedJunctionRoad, intersection_network, plan_route
from map_sim.maps import draw_intersection


def _crossing_pair(road_class):
    """Car A stands inside the junction where its straight path (road 0, priority 1) crosses
    that of car B, which arrives at 8 m/s from road 1 (priority 3) with ~24 m to go."""
    net = intersection_network(draw_intersection(3))
    lane_a, lane_b, path_b = (net.get_lane(i) for i in [("ir0", "il2", 0), ("o1", "ir1", 0), ("ir1", "il3", 0)])
    sa, sb = np.linspace(0, lane_a.length, 300), np.linspace(0, path_b.length, 300)
    pa = np.array([lane_a.position(x, 0) for x in sa])
    pb = np.array([path_b.position(x, 0) for x in sb])
    crossing = np.unravel_index(np.argmin(np.linalg.norm(pa[:, None] - pb[None], axis=-1)), (300, 300))[0]
    road = road_class(network=net, np_random=np.random.RandomState(0))
    a = IDMVehicle.make_on_lane(road, ("ir0", "il2", 0), longitudinal=float(sa[crossing]), speed=0.0)
    b = IDMVehicle.make_on_lane(road, ("o1", "ir1", 0), longitudinal=lane_b.length - 1.0, speed=8.0)
    road.vehicles = [a, b]
    plan_route(b, "o3")
    assert road.is_conflict_possible(a, b)  # the situation the rule is about
    road.enforce_road_rules()
    return a, b


@pytest.mark.parametrize("road_class, a_yields", [(RegulatedRoad, True), (CommittedJunctionRoad, False)])
def test_the_car_inside_the_junction_clears_it_and_the_one_outside_yields(road_class, a_yields):
    # highway-env stops the lower-priority car wherever it is — A, mid-junction — and two cars
    # yielding to each other there stood for good. On generated junctions B waits instead.
    a, b = _crossing_pair(road_class)
    assert getattr(a, "is_yielding", False) is a_yields
    assert getattr(b, "is_yielding", False) is not a_yields
    assert (b.target_speed == 0.0) is not a_yields  # a yielding car is told to stop


def _yield_state(road) -> list[tuple]:
    return [(bool(getattr(v, "is_yielding", False)), float(getattr(v, "target_speed", -1.0)),
             getattr(v, "yield_timer", None)) for v in road.vehicles]


def test_the_fast_rule_decides_as_highway_envs_on_recorded_junction_states():
    # CommittedJunctionRoad.enforce_road_rules predicts each car once and skips far pairs;
    # highway-env's loop (with the same respect_priorities) must reach the same yields on the
    # states two generated-junction episodes pass through, some of them with cars yielding.
    import copy

    from map_sim.policy import make_policy
    from map_sim.rollout import ClosedLoop
    from map_sim.scenarios import get_scenario

    loop, policy = ClosedLoop(get_scenario("intersection-v2")), make_policy("expert")
    compared = yields = 0
    for seed in (100005, 100024):
        loop.reset(seed)
        policy.reset(seed)
        done = False
        while not done:
            road = loop.backend._env.road
            assert type(road) is CommittedJunctionRoad
            theirs, ours = copy.deepcopy(road), copy.deepcopy(road)
            RegulatedRoad.enforce_road_rules(theirs)
            ours.enforce_road_rules()
            assert _yield_state(ours) == _yield_state(theirs)
            compared += 1
            yields += sum(state[0] for state in _yield_state(theirs))
            done = loop.advance(policy.act(loop.observe(policy.needs_privileged)))
    loop.close()
    assert compared > 80 and yields >= 10
