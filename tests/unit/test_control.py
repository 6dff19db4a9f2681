import numpy as np
import pytest

from map_sim.control import WorldPlan, track
from map_sim.types import EgoState, Plan

T = np.arange(1, 11) * 0.5


def plan_from(points):
    return Plan(np.asarray(points, float))


def test_straight_plan_no_steering_and_speed_feedback():
    ego = EgoState(0.0, 0.0, 0.0, 5.0)
    faster = WorldPlan.from_plan(plan_from(np.stack([8.0 * T, 0 * T], -1)), ego, 0.0)
    c = track(faster, ego, 0.0)
    assert c.steering == pytest.approx(0.0) and c.acceleration > 0
    slower = WorldPlan.from_plan(plan_from(np.stack([2.0 * T, 0 * T], -1)), ego, 0.0)
    assert track(slower, ego, 0.0).acceleration < 0


def test_plan_to_the_left_steers_left_in_any_world_heading():
    for heading in (0.0, 2.0, -2.5):
        ego = EgoState(3.0, -4.0, heading, 5.0)
        left = WorldPlan.from_plan(plan_from(np.stack([5.0 * T, 0.3 * T**2], -1)), ego, 0.0)
        assert track(left, ego, 0.0).steering > 0


def test_stop_plan_brakes_and_holds():
    ego = EgoState(0.0, 0.0, 0.0, 3.0)
    stop = WorldPlan.from_plan(plan_from(np.zeros((10, 2))), ego, 0.0)
    c = track(stop, ego, 0.0)
    assert c.steering == 0.0 and c.acceleration < 0
    still = EgoState(0.0, 0.0, 0.0, 0.0)
    assert track(WorldPlan.from_plan(plan_from(np.zeros((10, 2))), still, 0.0), still, 0.0).acceleration <= 0


def test_world_plan_speed_profile():
    ego = EgoState(0.0, 0.0, 0.0, 0.0)
    wp = WorldPlan.from_plan(plan_from(np.stack([2.0 * T, 0 * T], -1)), ego, 10.0)
    assert wp.speed_at(0.2) == pytest.approx(2.0) and wp.s[-1] == pytest.approx(10.0)  # x = 2 t
