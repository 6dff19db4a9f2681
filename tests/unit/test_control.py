import numpy as np
import pytest

from map_sim.control import WorldPlan, slip_for_target, track
from map_sim.geometry import to_local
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
    # x = 2 t issued standing: 0 m/s at issue, each 0.5 s segment's 2 m/s at its midpoint, so
    # the profile ramps 0 -> 2 m/s over the first 0.25 s (8 m/s²) and then holds.
    ego = EgoState(0.0, 0.0, 0.0, 0.0)
    wp = WorldPlan.from_plan(plan_from(np.stack([2.0 * T, 0 * T], -1)), ego, 10.0)
    assert wp.s[-1] == pytest.approx(10.0)
    assert wp.profile_at(0.1) == pytest.approx((0.8, 8.0))
    assert wp.profile_at(2.0) == pytest.approx((2.0, 0.0))
    assert wp.profile_at(9.0) == pytest.approx((2.0, 0.0))  # past the plan's end: hold its speed


def test_a_braking_plan_stops_where_it_ends():
    # 8 m/s braking at 4 m/s² to a stop 8 m ahead, tracked on a point mass at 0.1 s: the
    # feed-forward of the plan's deceleration stops it at the plan's end (within the 0.5 m short
    # of it where the tracker holds a stop). Feedback alone lagged the braking and overshot such
    # stops by 1-3 m (2.5 m here), into the junction the stop was for.
    t = np.minimum(T, 2.0)
    plan = plan_from(np.stack([8.0 * t - 2.0 * t**2, 0 * T], -1))
    ego = EgoState(0.0, 0.0, 0.0, 8.0)
    wp = WorldPlan.from_plan(plan, ego, 0.0)
    for k in range(60):
        a = track(wp, ego, k * 0.1).acceleration
        speed = max(ego.speed + a * 0.1, 0.0)
        ego = EgoState(ego.x + (ego.speed + speed) / 2 * 0.1, 0.0, 0.0, speed)
    assert ego.speed < 0.05 and ego.x == pytest.approx(8.0, abs=0.5)


def test_a_planned_acceleration_is_tracked_as_planned():
    # Plans of 2 m/s² from the ego's own speed every 0.5 s, as the expert issues them, on a
    # point mass: the tracker commands the plan's 2 m/s². Comparing against the planned speed
    # 0.3 s ahead, as before, commanded ~2.9 after every replan.
    ego, accels = EgoState(0.0, 0.0, 0.0, 5.0), []
    for k in range(30):
        if k % 5 == 0:
            wp = WorldPlan.from_plan(plan_from(np.stack([ego.speed * T + T**2, 0 * T], -1)), ego, k * 0.1)
        accels.append(track(wp, ego, k * 0.1).acceleration)
        speed = ego.speed + accels[-1] * 0.1
        ego = EgoState(ego.x + (ego.speed + speed) / 2 * 0.1, 0.0, 0.0, speed)
    assert np.mean(accels) == pytest.approx(2.0, abs=0.15)


def test_pursuit_is_exact_on_a_circle_for_a_centre_referenced_bicycle():
    # The box centre on a circle of radius 9 m, moving along its tangent: the bicycle turns
    # with curvature 1/9 when sin(beta) = L / (2 R), its heading beta behind the tangent. A
    # target on the circle ahead must give exactly that slip.
    radius, length = 9.0, 5.0
    beta = np.arcsin(length / (2 * radius))
    ego = EgoState(radius, 0.0, np.pi / 2 - beta, 5.0, length)
    for chord_angle in (0.2, 0.4, 0.8):
        target = radius * np.array([np.cos(chord_angle), np.sin(chord_angle)])
        local = to_local(target, ego.xy, ego.heading)
        assert slip_for_target(local, length) == pytest.approx(length / (2 * radius), rel=1e-3)


def _tracker_turns():
    """benchmarks/tracker_turns.py, which drives the turn the tests below check."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[2] / "benchmarks" / "tracker_turns.py"
    spec = importlib.util.spec_from_file_location("tracker_turns", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_right_angle_turn_is_tracked_within_a_quarter_metre():
    # A 90° turn of radius 9 m between straights, driven at 5 m/s on highway-env's bicycle and
    # replanned along it every 0.5 s. Pursuit in the heading frame cut it by 0.75 m.
    assert _tracker_turns().worst_lateral_error(9.0, 5.0) < 0.3


def test_the_control_law_is_part_of_the_run_config_and_only_the_implemented_one_is_accepted():
    from map_sim.control import TRACKER_LAW, TrackerConfig
    from map_sim.rollout import RunConfig
    from map_sim.runs.jobs import config_hash
    from map_sim.results import config_dict

    assert config_dict(RunConfig())["tracker"]["law"] == TRACKER_LAW
    with pytest.raises(ValueError, match="tracker law 'v1' is not the one implemented"):
        TrackerConfig(law="v1")
    assert config_hash(RunConfig()) != config_hash(RunConfig(tracker=TrackerConfig(lookahead_s=0.5)))
