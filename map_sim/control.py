"""Trajectory tracker: pure pursuit for steering, a P controller with feed-forward for speed.

The plan is fixed in the world frame when it is issued, then tracked at the simulator rate
until the next plan. Gains suit highway-env's kinematic bicycle (wheelbase = box length).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from map_sim.geometry import interpolate_polyline, polyline_arclength, project_to_polyline, to_local, to_parent
from map_sim.types import Control, EgoState, Plan


@dataclass(frozen=True)
class TrackerConfig:
    """lookahead = clip(lookahead_s × speed, min, max) m; speed_gain 1/s, distance_gain 1/s²
    (on the arc-length error against the plan's timing); limits m/s², rad."""

    lookahead_s: float = 0.6
    lookahead_min_m: float = 3.0
    lookahead_max_m: float = 15.0
    speed_gain: float = 1.5
    distance_gain: float = 0.5
    speed_preview_s: float = 0.3
    accel_min: float = -6.0
    accel_max: float = 3.0
    steering_max: float = np.pi / 4

    def lookahead_m(self, speed):
        """The pure pursuit's lookahead (m) at ``speed`` (m/s, a float or an array)."""
        return np.clip(self.lookahead_s * speed, self.lookahead_min_m, self.lookahead_max_m)


@dataclass(frozen=True)
class WorldPlan:
    """A plan anchored in the world: path (11, 2) incl. the start pose, times (11,) s from issue,
    arc lengths (11,) m, issued at ``t0`` s with the ego at ``v0`` m/s."""

    path: np.ndarray
    times: np.ndarray
    s: np.ndarray
    t0: float
    v0: float

    @classmethod
    def from_plan(cls, plan: Plan, ego: EgoState, t0: float) -> WorldPlan:
        local = np.concatenate([np.zeros((1, 2)), plan.waypoints])
        path = to_parent(local, ego.xy, ego.heading)
        times = np.arange(len(local)) * plan.dt
        return cls(path, times, polyline_arclength(path), t0, float(ego.speed))

    def profile_at(self, t: float) -> tuple[float, float]:
        """Planned speed (m/s) and acceleration at ``t``: piecewise linear from the issue speed
        through each segment's mean speed at its midpoint."""
        mids = np.concatenate([[0.0], (self.times[1:] + self.times[:-1]) / 2])
        speeds = np.concatenate([[self.v0], np.diff(self.s) / np.diff(self.times)])
        k = int(np.clip(np.searchsorted(mids, t, side="right") - 1, 0, len(mids) - 2))
        slope = (speeds[k + 1] - speeds[k]) / (mids[k + 1] - mids[k])
        return float(np.interp(t, mids, speeds)), float(slope if t < mids[-1] else 0.0)


def track(plan: WorldPlan, ego: EgoState, time: float, config: TrackerConfig = TrackerConfig()) -> Control:
    """Control that follows ``plan`` from state ``ego`` at simulation ``time`` (s)."""
    tau = time - plan.t0
    s_ego, _ = project_to_polyline(ego.xy[None], plan.path, plan.s)
    # Speed feedback plus a distance term, so the ego keeps to the plan's timing (and stops
    # where a stopping plan ends) rather than only matching its speeds.
    s_err = float(np.interp(tau, plan.times, plan.s)) - float(s_ego[0])
    v_ref, a_ff = plan.profile_at(tau + config.speed_preview_s)
    accel = a_ff + config.speed_gain * (v_ref - ego.speed) + config.distance_gain * s_err
    if v_ref < 0.05 and s_err < 0.5:
        accel = min(accel, config.speed_gain * (0.0 - ego.speed))  # hold a stop, never creep
    accel = float(np.clip(accel, config.accel_min, config.accel_max))

    if plan.s[-1] < 0.5:  # a stop-in-place plan: hold the wheel straight
        return Control(accel, 0.0)
    lookahead = float(config.lookahead_m(ego.speed))
    target = interpolate_polyline(plan.path, plan.s, s_ego + lookahead)[0]
    local = to_local(target, ego.xy, ego.heading)
    dist2 = max(float(local @ local), 1e-6)
    curvature = 2.0 * local[1] / dist2
    # Kinematic bicycle as highway-env integrates it: yaw rate = v sin(beta) / (L/2),
    # beta = atan(tan(delta) / 2), so curvature k needs sin(beta) = k L / 2.
    sin_beta = np.clip(curvature * ego.length / 2.0, -0.99, 0.99)
    steering = float(np.arctan(2.0 * np.tan(np.arcsin(sin_beta))))
    return Control(accel, float(np.clip(steering, -config.steering_max, config.steering_max)))
