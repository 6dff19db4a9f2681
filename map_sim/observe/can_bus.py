"""Ego CAN-bus status from pose differences, and the driving command from the route."""

from __future__ import annotations

import numpy as np

from map_sim.events import route_progress_m
from map_sim.geometry import interpolate_polyline, to_local, wrap_angle
from map_sim.types import COMMAND_FORWARD, COMMAND_LEFT, COMMAND_RIGHT, CanBus, Route

COMMAND_LATERAL_M = 2.0  # UniV2X/nuScenes rule: lateral offset of the target beyond ±2 m
COMMAND_MIN_LOOKAHEAD_M = 25.0
COMMAND_HORIZON_S = 5.0


def turn_command(line: np.ndarray) -> int:
    """A route's overall turn (COMMAND_*) from its polyline (N, 2): a heading change beyond
    ±45° from its first segment to its last is a left/right turn."""
    h0 = np.arctan2(*(line[1] - line[0])[::-1])
    h1 = np.arctan2(*(line[-1] - line[-2])[::-1])
    turn = float(wrap_angle(h1 - h0))
    if turn > np.pi / 4:
        return COMMAND_LEFT
    if turn < -np.pi / 4:
        return COMMAND_RIGHT
    return COMMAND_FORWARD


def route_command(route: Route, x: float, y: float, heading: float, speed: float) -> int:
    """Command (COMMAND_*) from the route point one planning horizon ahead, in the ego frame."""
    s0 = route_progress_m(route, np.array([[x, y]]))
    lookahead = max(COMMAND_MIN_LOOKAHEAD_M, COMMAND_HORIZON_S * speed)
    target = interpolate_polyline(route.centreline, route.s, np.minimum(s0 + lookahead, route.length))
    lateral = float(to_local(target, np.array([x, y]), heading)[0, 1])
    if lateral >= COMMAND_LATERAL_M:
        return COMMAND_LEFT
    if lateral <= -COMMAND_LATERAL_M:
        return COMMAND_RIGHT
    return COMMAND_FORWARD


def can_bus_from_poses(
    times: np.ndarray,
    poses: np.ndarray,
    reported_speed: float,
    command: int,
    fixed_dt: float | None = None,
) -> CanBus:
    """Speed, accelerations and yaw rate from the last three poses.

    times (K,) s, poses (K, 3) world x, y, heading, oldest first, K >= 1. Differences use the
    actual intervals between the given times, or ``fixed_dt`` for every interval when set
    (the nominal-rate convention some datasets use). With fewer than two poses the speed is
    ``reported_speed`` and the derivatives are zero; with two, accelerations are zero.
    """
    times, poses = np.asarray(times, float), np.asarray(poses, float)
    heading = float(wrap_angle(poses[-1, 2]))
    if len(poses) < 2:
        return CanBus(float(reported_speed), 0.0, 0.0, 0.0, heading, command, 0.0)
    dts = np.full(len(times) - 1, fixed_dt) if fixed_dt is not None else np.diff(times)
    if np.any(dts <= 0):
        raise ValueError(f"pose times must increase, got intervals {dts.tolist()}")
    vel = np.diff(poses[:, :2], axis=0) / dts[:, None]  # (K-1, 2) world
    v_ego = to_local(vel, np.zeros(2), heading)  # rotate into the current ego frame
    yaw_rate = float(wrap_angle(poses[-1, 2] - poses[-2, 2]) / dts[-1])
    accel = np.zeros(2)
    if len(vel) >= 2:
        accel = (v_ego[-1] - v_ego[-2]) / dts[-1]
    return CanBus(
        speed=float(np.hypot(*vel[-1])),
        accel_lon=float(accel[0]),
        accel_lat=float(accel[1]),
        yaw_rate=yaw_rate,
        heading=heading,
        command=command,
        dt=float(dts[-1]),
    )
