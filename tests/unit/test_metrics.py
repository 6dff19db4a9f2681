"""Golden tests: hand-built logs whose metric values are worked out by hand."""

import math

import numpy as np
import pytest

from map_sim.metrics import closed_loop as cl
from map_sim.metrics.aggregate import aggregate, bootstrap_interval, score_episode, wilson_interval
from map_sim.metrics.facts import EpisodeFacts
from map_sim.metrics.registry import get_metric, register
from map_sim.registry import UnknownNameError
from map_sim.types import WorldState
from tests.builders import constant_speed, make_log, plan_call

DT = 0.1


def facts(log):
    return EpisodeFacts(log)


def test_rear_end_while_stopped_is_a_collision_but_not_at_fault():
    ego = np.tile([0.0, 0.0, 0.0, 0.0], (21, 1))
    # Agent 7 from behind at 5 m/s: its front (x + 2.5) meets the ego's rear (-2.5) at x = -5, step 10.
    agents = [[(0, 7, -10.0 + 0.5 * t, 0.0, 0.0, 5.0)] for t in range(21)]
    f = facts(make_log(ego, agents))
    assert cl.collision(f) == 1.0
    assert [(c.step, c.agent_id, c.kind, c.at_fault) for c in f.contacts] == [(10, 7, "stopped_ego", False)]
    assert cl.at_fault_collision(f) == 0.0


def test_rear_end_while_moving_is_active_rear_not_at_fault():
    ego = constant_speed(0.0, 1.0, 21)
    agents = [[(0, 3, -10.0 + 0.6 * t, 0.0, 0.0, 6.0)] for t in range(21)]
    f = facts(make_log(ego, agents))
    assert [c.kind for c in f.contacts] == ["active_rear"]
    assert cl.at_fault_collision(f) == 0.0


def test_head_on_is_active_front_at_fault_at_the_hand_computed_step():
    ego = constant_speed(0.0, 5.0, 21)
    # Closing at 10 m/s over a 15 m gap between bumpers: contact at 1.5 s = step 15.
    agents = [[(1, 9, 20.0 - 0.5 * t, 0.0, math.pi, 5.0)] for t in range(21)]
    f = facts(make_log(ego, agents))
    assert [(c.step, c.kind, c.at_fault) for c in f.contacts] == [(15, "active_front", True)]
    assert cl.at_fault_collision(f) == 1.0


def test_hitting_a_stopped_vehicle_is_at_fault():
    ego = constant_speed(0.0, 5.0, 41)
    agents = [[(0, 1, 20.0, 0.0, 0.0, 0.0)] for _ in range(41)]
    f = facts(make_log(ego, agents))
    assert [(c.kind, c.at_fault) for c in f.contacts] == [("stopped_track", True)]


def _side_impact(ego_y):
    ego = constant_speed(0.0, 1.0, 31, y=ego_y)
    # Agent crossing from the right at x = 0.5, heading +y at 5 m/s: it reaches the ego's side.
    agents = [[(0, 4, 0.5, -8.0 + 0.5 * t, math.pi / 2, 5.0)] for t in range(31)]
    return facts(make_log(ego, agents))


def test_lateral_contact_in_one_lane_is_not_at_fault():
    f = _side_impact(0.0)
    assert [(c.step, c.kind, c.at_fault) for c in f.contacts] == [(9, "active_lateral", False)]


def test_lateral_contact_straddling_the_lane_edge_is_at_fault():
    f = _side_impact(1.5)
    assert [(c.kind, c.at_fault) for c in f.contacts] == [("active_lateral", True)]


def test_first_contact_per_agent_only():
    ego = np.tile([0.0, 0.0, 0.0, 0.0], (5, 1))
    agents = [[(0, 2, 0.0, 1.0, 0.0, 0.0)] for _ in range(5)]  # overlapping all along
    assert len(facts(make_log(ego, agents)).contacts) == 1


@pytest.mark.parametrize("y, expected", [(1.4, 1.0), (1.2, 0.0), (-1.4, 1.0)])
def test_offroad_threshold_is_0_3_m_beyond_the_edge(y, expected):
    # Lane edge at |y| = 2; the ego's outer corners sit at |y| + 1: 0.4 m out is off-road, 0.2 m not.
    f = facts(make_log(constant_speed(0.0, 1.0, 5, y=y)))
    assert cl.offroad(f) == expected
    assert f.corner_offroad_m.max() == pytest.approx(max(abs(y) + 1 - 2, 0.0), abs=1e-9)


def test_route_completion_is_progress_over_length():
    f = facts(make_log(constant_speed(0.0, 10.0, 51)))  # 0 -> 50 m on a 100 m route
    assert cl.route_completion(f) == pytest.approx(0.5)


def test_min_ttc_constant_velocity_projection():
    # Ego at 10 m/s, stationary car whose rear is 14.5 m then 13.5 m ahead of the bumper:
    # first 0.1 s step with overlap is 1.5 s then 1.4 s.
    ego = np.array([[0.0, 0.0, 0.0, 10.0], [1.0, 0.0, 0.0, 10.0]])
    agents = [[(0, 1, 19.5, 0.0, 0.0, 0.0)]] * 2
    f = facts(make_log(ego, agents))
    assert cl.min_ttc(f) == pytest.approx(1.4)
    assert f.ttc_s == pytest.approx([1.5, 1.4])  # per step, as the recorder logs it
    assert cl.ttc_ok(f) == 1.0


def test_min_ttc_ignores_agents_behind_and_caps_at_horizon():
    ego = constant_speed(0.0, 5.0, 3)
    agents = [[(0, 1, -8.0 + 1.0 * t, 0.0, 0.0, 10.0)] for t in range(3)]  # faster car behind
    assert cl.min_ttc(facts(make_log(ego, agents))) == 3.0


def test_ttc_below_threshold_fails_ttc_ok():
    ego = np.array([[0.0, 0.0, 0.0, 10.0]] * 2)
    agents = [[(0, 1, 11.0, 0.0, 0.0, 0.0)]] * 2  # 6 m gap at 10 m/s -> 0.6 s
    f = facts(make_log(ego, agents))
    assert cl.min_ttc(f) == pytest.approx(0.6)
    assert cl.ttc_ok(f) == 0.0


def test_comfort_constant_speed_ok_hard_braking_not():
    assert cl.comfort_ok(facts(make_log(constant_speed(0.0, 8.0, 30)))) == 1.0
    t = np.arange(16) * DT
    braking = np.stack([10 * t - 3 * t**2, 0 * t, 0 * t, 10 - 6 * t], -1)  # -6 m/s² < -4.05
    f = facts(make_log(braking))
    assert f.kinematics["accel_lon"] == pytest.approx(np.full(16, -6.0), abs=1e-6)
    assert cl.comfort_ok(f) == 0.0


@pytest.mark.parametrize("speed, expected", [(-1.0, 1.0), (3.0, 0.5), (7.0, 0.0)])
def test_direction_ok_against_flow_over_one_second(speed, expected):
    # Reversing along the +x lane at `speed` m/s for 3 s: `speed` m against flow per 1 s window.
    ego = constant_speed(50.0, speed, 31, heading=math.pi)
    ego[:, 3] = abs(speed)
    assert cl.direction_ok(facts(make_log(ego))) == expected


@pytest.mark.parametrize("speed, expected", [(10.0, 1.0), (11.115, 0.5), (12.23, 0.0), (15.0, 0.0)])
def test_speed_ok_integrated_overspeed(speed, expected):
    f = facts(make_log(constant_speed(0.0, speed, 21)))  # limit 10 m/s
    assert cl.speed_ok(f) == pytest.approx(expected, abs=1e-9)


def test_red_light_reads_backend_flags():
    log = make_log(constant_speed(0.0, 5.0, 3))
    assert cl.red_light(facts(log)) == 0.0
    frames = list(log.frames)
    w = frames[1].world
    frames[1] = type(frames[1])(WorldState(w.time, w.step, w.ego, w.agents, ego_entered_red=True), None)
    assert cl.red_light(facts(type(log)(log.context, log.policy, tuple(frames), log.termination))) == 1.0


def test_plan_latency_and_invalid_counts():
    calls = {1: plan_call(10.0), 2: plan_call(20.0), 3: plan_call(30.0, invalid=True), 4: plan_call(140.0)}
    f = facts(make_log(constant_speed(0.0, 5.0, 6), plan_calls=calls))
    assert cl.plan_latency_ms(f) == 25.0
    assert cl.plan_latency_p95_ms(f) == pytest.approx(np.percentile([10, 20, 30, 140], 95))
    assert cl.plan_over_budget(f) == 1.0  # 140 ms > the 100 ms default budget
    assert cl.plan_invalid(f) == 1.0


def test_score_by_hand():
    full = facts(make_log(constant_speed(0.0, 10.0, 101), termination="route_end"))
    assert cl.score(full) == pytest.approx(1.0)
    assert cl.success(full) == 1.0
    half = facts(make_log(constant_speed(0.0, 10.0, 51)))
    assert cl.score(half) == pytest.approx((5 * 0.5 + 5 + 4 + 2) / 16)
    assert cl.success(half) == 0.0
    short = facts(make_log(constant_speed(0.0, 10.0, 16)))  # 15 % of the route
    assert cl.score(short) == 0.0


def test_score_zero_on_at_fault_collision_and_offroad():
    ego = constant_speed(0.0, 5.0, 21)
    head_on = [[(1, 9, 20.0 - 0.5 * t, 0.0, math.pi, 5.0)] for t in range(21)]
    assert cl.score(facts(make_log(ego, head_on))) == 0.0
    assert cl.score(facts(make_log(constant_speed(0.0, 10.0, 60, y=1.5)))) == 0.0


def test_score_episode_covers_every_registered_metric():
    values = score_episode(make_log(constant_speed(0.0, 10.0, 101), termination="route_end"))
    assert values["success"] == 1.0 and values["collision"] == 0.0
    assert set(values) >= {"collision", "at_fault_collision", "offroad", "route_completion", "min_ttc", "score"}


def test_registry_refuses_duplicates_and_unknown_names():
    with pytest.raises(ValueError, match="already registered"):
        register("collision", "rate", "again")(lambda f: 0.0)
    with pytest.raises(UnknownNameError, match="valid: .*collision"):
        get_metric("colision")
    with pytest.raises(ValueError, match="kind"):
        register("x", "median", "bad kind")


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(0, 20)
    assert lo == 0.0 and hi == pytest.approx(1.959964**2 / (20 + 1.959964**2), rel=1e-6)
    lo, hi = wilson_interval(10, 20)
    assert lo == pytest.approx(1 - hi) and lo == pytest.approx(0.2993, abs=1e-4)


def test_bootstrap_interval_is_deterministic_and_bounded():
    values = np.array([0.0, 0.0, 1.0, 0.5, 0.25])
    a, b = bootstrap_interval(values), bootstrap_interval(values)
    assert a == b and 0.0 <= a[0] <= values.mean() <= a[1] <= 1.0


def test_aggregate_names_rates_and_means():
    eps = [{**dict.fromkeys(score_episode(make_log(constant_speed(0.0, 1.0, 3))), 0.0), "collision": c} for c in (0, 1, 1, 0)]
    agg = aggregate(eps)
    assert agg["collision_rate"]["mean"] == 0.5 and agg["collision_rate"]["n"] == 4
    assert agg["collision_rate"]["ci95"] == list(wilson_interval(2, 4))
    assert "score" in agg and "collision" not in agg
    with pytest.raises(ValueError):
        aggregate([])
