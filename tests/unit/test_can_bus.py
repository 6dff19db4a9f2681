import math

import numpy as np
import pytest

from map_sim.observe.can_bus import can_bus_from_poses, route_command
from map_sim.types import COMMAND_FORWARD, COMMAND_LEFT, COMMAND_RIGHT, Route
from map_sim.geometry import polyline_arclength


def test_straight_constant_speed():
    times = np.array([0.0, 0.1, 0.2])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    cb = can_bus_from_poses(times, poses, reported_speed=0.0, command=2)
    assert (cb.speed, cb.accel_lon, cb.accel_lat, cb.yaw_rate, cb.dt) == pytest.approx((10.0, 0.0, 0.0, 0.0, 0.1))


def test_circle_gives_yaw_rate_and_centripetal_accel():
    v, radius, dt = 10.0, 50.0, 0.1
    w = v / radius
    t = np.arange(3) * dt
    poses = np.stack([radius * np.sin(w * t), radius * (1 - np.cos(w * t)), w * t], -1)
    cb = can_bus_from_poses(t, poses, 0.0, 1)
    assert cb.yaw_rate == pytest.approx(w, rel=1e-9)
    assert cb.accel_lat == pytest.approx(v**2 / radius, rel=0.01)
    assert cb.accel_lon == pytest.approx(0.0, abs=0.05)
    assert cb.speed == pytest.approx(v, rel=1e-3)


def test_actual_versus_fixed_interval():
    # A late frame (0.15 s instead of 0.1 s): actual dt reads the true speed, fixed overstates it.
    times = np.array([0.0, 0.1, 0.25])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.5, 0.0, 0.0]])
    actual = can_bus_from_poses(times, poses, 0.0, 2)
    fixed = can_bus_from_poses(times, poses, 0.0, 2, fixed_dt=0.1)
    assert actual.speed == pytest.approx(10.0) and actual.accel_lon == pytest.approx(0.0)
    assert fixed.speed == pytest.approx(15.0) and fixed.accel_lon == pytest.approx(50.0)


def test_single_pose_uses_reported_speed_and_wraps_heading():
    cb = can_bus_from_poses(np.array([0.0]), np.array([[0.0, 0.0, 3 * math.pi / 2]]), 4.0, 0)
    assert cb.speed == 4.0 and cb.accel_lon == 0.0 and cb.heading == pytest.approx(-math.pi / 2)


def test_non_increasing_times_rejected():
    with pytest.raises(ValueError, match="increase"):
        can_bus_from_poses(np.array([0.0, 0.0]), np.zeros((2, 3)), 0.0, 2)


def _route(points):
    line = np.asarray(points, float)
    return Route(("x",), line, polyline_arclength(line), COMMAND_FORWARD)


@pytest.mark.parametrize(
    "end, expected", [((0.0, 30.0), COMMAND_LEFT), ((0.0, -30.0), COMMAND_RIGHT), ((60.0, 0.0), COMMAND_FORWARD)]
)
def test_route_command_from_the_route_ahead(end, expected):
    route = _route([(-20.0, 0.0), (0.0, 0.0), end])
    assert route_command(route, -10.0, 0.0, 0.0, speed=5.0) == expected


def test_route_command_forward_once_the_turn_is_behind():
    route = _route([(-20.0, 0.0), (0.0, 0.0), (0.0, 60.0)])
    assert route_command(route, 0.0, 5.0, math.pi / 2, speed=5.0) == COMMAND_FORWARD
