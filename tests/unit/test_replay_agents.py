"""Tracks of a replayed log and its agents, on hand-built tracks with known answers."""

import numpy as np
import pytest

from map_sim.backends.replay_agents import ReplayAgents, idm_accel, IdmConfig
from map_sim.dair.tracks import Track, fitted_speed
from map_sim.events import ego_collides
from map_sim.types import AGENT_VEHICLE, Agents, EgoState, WorldState


def straight_track(speed=10.0, duration=5.0, dt=0.1, key="7", y=0.0):
    times = np.arange(0.0, duration + 1e-9, dt)
    xy = np.stack([speed * times, np.full_like(times, y)], -1)
    return Track(key, AGENT_VEHICLE, 5.0, 2.0, times, xy, np.zeros_like(times), np.full_like(times, speed))


def test_a_track_interpolates_between_labels_and_is_out_of_view_outside_them_and_across_gaps():
    times = np.array([0.0, 0.1, 0.2, 1.0])
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 2.0], [3.0, 2.0]])
    heading = np.unwrap(np.array([3.1, -3.1, -3.1, -3.1]))  # across ±π: the short way round
    track = Track("1", AGENT_VEHICLE, 4.0, 2.0, times, xy, heading, np.array([10.0, 10.0, 20.0, 0.0]))
    xy_mid, h_mid, v_mid = track.state_at(0.15)
    assert xy_mid == pytest.approx([1.5, 1.0]) and v_mid == pytest.approx(15.0)
    heading_between = track.state_at(0.05)[1]
    assert abs(abs(heading_between) - np.pi) < 1e-6  # halfway from 3.1 to -3.1 the short way is ±π, not 0
    assert track.state_at(0.6) is None  # a 0.8 s gap: out of view
    assert track.state_at(-0.01) is None and track.state_at(1.01) is None
    assert track.state_at(1.0)[0] == pytest.approx([3.0, 2.0])


def test_a_fitted_speed_is_exact_for_constant_acceleration():
    times = np.array([0.0, 0.11, 0.19, 0.32, 0.4, 0.52, 0.6, 0.69])
    xy = np.stack([5.0 * times + times**2, np.zeros(8)], -1) @ np.array([[0.6, 0.8], [-0.8, 0.6]])
    assert fitted_speed(times, xy) == pytest.approx(5.0 + 2.0 * times)  # a quadratic fits it exactly


def test_a_fitted_speed_is_close_where_one_frame_differences_are_not():
    # An export: the simulator moved the car every 0.1 s, the stamps written jitter by ±15 ms.
    rng = np.random.default_rng(0)
    true_t = np.arange(0.0, 5.0, 0.1)
    xy = np.stack([10.0 * true_t, np.zeros(len(true_t))], -1)
    for _ in range(5):
        stamps = true_t + rng.uniform(-0.015, 0.015, len(true_t))
        fitted = fitted_speed(stamps, xy)
        one_frame = np.linalg.norm(np.diff(xy, axis=0), axis=1) / np.diff(stamps)
        # Worst at the ends, where the window is one-sided (0.6 m/s seen), 0.3 m/s inside.
        assert np.abs(fitted - 10.0).max() < 0.8 and np.abs(fitted[5:-5] - 10.0).max() < 0.4
        assert np.abs(one_frame - 10.0).max() > 2.0


def test_a_fitted_speed_stands_for_a_lone_label_and_never_goes_negative():
    assert fitted_speed(np.array([0.0]), np.array([[3.0, 4.0]])) == pytest.approx([0.0])
    gaps = fitted_speed(np.array([0.0, 2.0, 4.0]), np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]))
    assert gaps == pytest.approx([0.0, 0.0, 0.0])  # each label alone in its second
    assert fitted_speed(np.array([0.0, 0.1]), np.array([[0.0, 0.0], [1.0, 0.0]])) == pytest.approx([10.0, 10.0])
    times = np.arange(0.0, 2.0, 0.1)
    stopping = np.stack([np.minimum(4.0 * times - times**2, 4.0), np.zeros(20)], -1)  # stops at t = 2
    assert (fitted_speed(times, stopping) >= 0.0).all()


def test_idm_free_road_and_standstill_behind_a_leader():
    cfg = IdmConfig()
    free = idm_accel(np.array([0.0]), np.array([10.0]), np.array([np.inf]), np.array([0.0]), np.array([2.0]), cfg)
    assert free[0] == pytest.approx(cfg.accel_max)
    at_gap = idm_accel(np.array([0.0]), np.array([10.0]), np.array([2.0]), np.array([0.0]), np.array([2.0]), cfg)
    assert at_gap[0] == pytest.approx(0.0)  # standing at the minimum gap: no push forward


def corner_track(speed=6.0, duration=8.0, dt=0.1, corner=20.0):
    """East along y = 0 to x = ``corner``, then north: a follower turning left."""
    times = np.arange(0.0, duration + 1e-9, dt)
    s = speed * times
    xy = np.stack([np.minimum(s, corner), np.maximum(s - corner, 0.0)], -1)
    heading = np.where(s < corner, 0.0, np.pi / 2)
    return Track("3", AGENT_VEHICLE, 5.0, 2.0, times, xy, heading, np.full_like(times, speed))


def _run(mode, ego, track=None, steps=50):
    agents = ReplayAgents([track or straight_track()], mode)
    dt, poses, touched, xs = 0.1, None, False, []
    for k in range(steps):
        poses = agents.poses(k * dt)
        a = Agents.empty(4)
        if len(poses.index):
            a.xy[0], a.heading[0], a.speed[0], a.length[0], a.width[0], a.valid[0] = poses.xy[0], poses.heading[0], poses.speed[0], 5.0, 2.0, True
            xs.append(float(poses.xy[0, 0]))
        touched |= ego_collides(WorldState(k * dt, k, ego, a))
        agents.advance(poses, k * dt, dt, ego)
    return touched, xs, agents


def test_a_logged_agent_drives_through_a_standing_ego_and_a_reactive_one_stops_behind_it():
    ego = EgoState(30.0, 0.0, 0.0, 0.0)  # standing in the agent's logged path
    touched, xs, _ = _run("log", ego)
    assert touched and xs[-1] == pytest.approx(49.0)  # the log does not care
    touched, xs, agents = _run("reactive", ego)
    assert not touched and agents.diverged[0]
    gap = ego.x - ego.length / 2 - (xs[-1] + 2.5)
    assert 0.5 < gap < 4.0 and xs[-1] == pytest.approx(xs[-2], abs=0.05)  # stopped, about IDM's minimum gap behind


def shifted(track, origin):
    return Track(track.key, track.kind, track.length, track.width, track.times, track.xy + origin, track.heading, track.speed)


def test_a_reactive_agent_stops_for_the_ego_far_from_the_world_origin():
    # Map coordinates of hundreds of kilometres (UTM): "is this leader the agent itself?" must
    # not be a relative tolerance, which at 4.4e6 m spans tens of metres.
    origin = np.array([450000.0, 4400000.0])
    ego = EgoState(origin[0] + 30.0, origin[1], 0.0, 0.0)
    touched, xs, agents = _run("reactive", ego, shifted(straight_track(), origin))
    assert not touched and agents.diverged[0]
    assert 0.5 < ego.x - ego.length / 2 - (xs[-1] + 2.5) < 4.0


def test_a_reactive_agent_turning_behind_the_ego_sees_it_round_the_corner():
    # The ego stands 4 m up the leg the agent turns into: never straight ahead of the agent
    # until the agent is at the corner, and by then the boxes touch.
    ego = EgoState(20.0, 4.0, np.pi / 2, 0.0)
    touched, _, _ = _run("log", ego, corner_track(), steps=80)
    assert touched
    touched, xs, agents = _run("reactive", ego, corner_track(), steps=80)
    assert not touched and agents.diverged[0] and xs[-1] < 20.0


def test_a_reactive_agent_sees_the_ego_standing_just_past_the_end_of_its_log():
    ego = EgoState(54.0, 0.0, 0.0, 0.0)  # the log ends at x = 50, its front at 52.5, past the ego's rear
    touched, _, _ = _run("log", ego, steps=60)
    assert touched
    touched, xs, agents = _run("reactive", ego, steps=60)
    assert not touched and agents.diverged[0]


def test_a_reactive_agent_keeps_to_its_log_while_the_ego_is_out_of_its_way():
    _, xs_log, _ = _run("log", EgoState(30.0, 8.0, 0.0, 0.0))
    _, xs_reactive, agents = _run("reactive", EgoState(30.0, 8.0, 0.0, 0.0))
    assert xs_reactive == xs_log and not agents.diverged.any()


def test_an_unknown_agent_mode_is_refused():
    with pytest.raises(ValueError, match="agents must be one of log, reactive"):
        ReplayAgents([], "smart")
