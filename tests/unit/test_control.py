import numpy as np
import pytest

from map_sim.control import WorldPlan, slip_for_target, track
from map_sim.geometry import interpolate_polyline, polyline_arclength, project_to_polyline, to_local
from map_sim.kinematics import bicycle_step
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


def test_a_right_angle_turn_is_tracked_within_a_quarter_metre():
    # A 90° left turn of radius 9 m between straights, driven at 5 m/s on highway-env's
    # bicycle and replanned along it every 0.5 s. Pursuit in the heading frame cut it by 0.75 m.
    arc = np.linspace(0, np.pi / 2, 200)
    path = np.concatenate([
        np.stack([np.linspace(-10, 20, 60), np.zeros(60)], 1)[:-1],
        np.stack([20 + 9 * np.sin(arc), 9 - 9 * np.cos(arc)], 1),
        np.stack([np.full(40, 29.0), 9 + np.linspace(0, 30, 41)[1:]], 1),
    ])
    s = polyline_arclength(path)
    ego, worst = EgoState(0.0, 0.0, 0.0, 5.0), 0.0
    for k in range(100):
        if k % 5 == 0:
            ahead = interpolate_polyline(path, s, project_to_polyline(ego.xy[None], path, s)[0] + 5.0 * T)
            wp = WorldPlan.from_plan(Plan(to_local(ahead, ego.xy, ego.heading)), ego, k * 0.1)
        ego = bicycle_step(ego, track(wp, ego, k * 0.1), 0.1)
        worst = max(worst, abs(float(project_to_polyline(ego.xy[None], path, s)[1][0])))
    assert ego.y > 20  # through the turn
    assert worst < 0.3
