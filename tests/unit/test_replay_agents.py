"""Tracks of a replayed log and its agents, on hand-built tracks with known answers."""

import numpy as np
import pytest

from map_sim.backends.replay_agents import ReplayAgents, idm_accel, IdmConfig
from map_sim.dair.tracks import Track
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


def test_idm_free_road_and_standstill_behind_a_leader():
    cfg = IdmConfig()
    free = idm_accel(np.array([0.0]), np.array([10.0]), np.array([np.inf]), np.array([0.0]), np.array([2.0]), cfg)
    assert free[0] == pytest.approx(cfg.accel_max)
    at_gap = idm_accel(np.array([0.0]), np.array([10.0]), np.array([2.0]), np.array([0.0]), np.array([2.0]), cfg)
    assert at_gap[0] == pytest.approx(0.0)  # standing at the minimum gap: no push forward


def _run(mode, ego):
    agents = ReplayAgents([straight_track()], mode)
    dt, poses, touched, xs = 0.1, None, False, []
    for k in range(50):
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


def test_a_reactive_agent_keeps_to_its_log_while_the_ego_is_out_of_its_way():
    _, xs_log, _ = _run("log", EgoState(30.0, 8.0, 0.0, 0.0))
    _, xs_reactive, agents = _run("reactive", EgoState(30.0, 8.0, 0.0, 0.0))
    assert xs_reactive == xs_log and not agents.diverged.any()


def test_an_unknown_agent_mode_is_refused():
    with pytest.raises(ValueError, match="agents must be one of log, reactive"):
        ReplayAgents([], "smart")
