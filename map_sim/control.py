"""Trajectory tracker: pure pursuit for steering, a P controller with feed-forward for speed.

The plan is fixed in the world frame when it is issued, then tracked at the simulator rate
until the next plan. Gains suit highway-env's kinematic bicycle (wheelbase = box length),
whose reference point is the box centre: it moves along heading + slip angle, not along the
heading, and pure pursuit is solved in that direction of motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from map_sim.geometry import interpolate_polyline, polyline_arclength, project_to_polyline, to_local, to_parent
from map_sim.types import Control, EgoState, Plan


# The control law ``track`` implements, recorded in every run's config (and so in its hash) so
# that a resumed run or a dataset never mixes episodes tracked by different laws. v1: pure
# pursuit in the heading frame, P control on the planned speed 0.3 s ahead; v2 (sixteenth
# session): + the plan's acceleration fed forward; v3: pursuit in the direction of motion
# (slip-compensated), feedback on the present planned speed. Change it with the law.
TRACKER_LAW = "v3"


@dataclass(frozen=True)
class TrackerConfig:
    """lookahead = clip(lookahead_s × speed, min, max) m; speed_gain 1/s, distance_gain 1/s²
    (on the arc-length error against the plan's timing); limits m/s², rad; ``law``: the control
    law's version (only ``TRACKER_LAW``, the one implemented, is accepted)."""

    lookahead_s: float = 0.6
    lookahead_min_m: float = 3.0
    lookahead_max_m: float = 15.0
    speed_gain: float = 1.5
    distance_gain: float = 0.5
    accel_min: float = -6.0
    accel_max: float = 3.0
    steering_max: float = np.pi / 4
    law: str = TRACKER_LAW

    def __post_init__(self) -> None:
        if self.law != TRACKER_LAW:
            raise ValueError(f"tracker law {self.law!r} is not the one implemented here ({TRACKER_LAW!r})")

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

    @cached_property
    def _profile(self) -> tuple[np.ndarray, np.ndarray]:
        """(knot times, speeds) of the speed profile, each (11,): built once per plan, read at
        every simulator step."""
        mids = np.concatenate([[0.0], (self.times[1:] + self.times[:-1]) / 2])
        speeds = np.concatenate([[self.v0], np.diff(self.s) / np.diff(self.times)])
        return mids, speeds

    def profile_at(self, t: float) -> tuple[float, float]:
        """Planned speed (m/s) and acceleration at ``t``: piecewise linear from the issue speed
        through each segment's mean speed at its midpoint."""
        mids, speeds = self._profile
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
    # Against the present planned speed: with the feed-forward, comparing against a later one
    # (the 0.3 s preview used before it) tracked a planned 2 m/s² at ~2.8.
    v_ref, a_ff = plan.profile_at(tau)
    accel = a_ff + config.speed_gain * (v_ref - ego.speed) + config.distance_gain * s_err
    if v_ref < 0.05 and s_err < 0.5:
        accel = min(accel, config.speed_gain * (0.0 - ego.speed))  # hold a stop, never creep
    accel = float(np.clip(accel, config.accel_min, config.accel_max))

    if plan.s[-1] < 0.5:  # a stop-in-place plan: hold the wheel straight
        return Control(accel, 0.0)
    lookahead = float(config.lookahead_m(ego.speed))
    target = interpolate_polyline(plan.path, plan.s, s_ego + lookahead)[0]
    local = to_local(target, ego.xy, ego.heading)
    steering = float(np.arctan(2.0 * np.tan(np.arcsin(slip_for_target(local, ego.length)))))
    return Control(accel, float(np.clip(steering, -config.steering_max, config.steering_max)))


def slip_for_target(local: np.ndarray, length: float, iterations: int = 4) -> float:
    """sin of the slip angle beta that takes the box centre on an arc to ``local`` (2,) m, the
    target in the ego's heading frame, for highway-env's kinematic bicycle of wheelbase
    ``length`` m (clipped to ±0.99).

    The centre moves along heading + beta on an arc of curvature k = 2 sin(beta) / L (yaw rate
    v sin(beta) / (L/2)). Pure pursuit's arc through the target, in the direction of motion, has
    k = 2 y_beta / d², y_beta = y cos(beta) − x sin(beta) the target's lateral offset in that
    direction: so k = 2 y cos(beta) / (d² + x L), solved by fixed-point iteration (each step
    shrinks the error by ~k L / 2). Taking y in the heading frame instead overstates k by
    (1 + L/d) on a turn and cut a 9 m radius corner by ~0.75 m.
    """
    x, y = float(local[0]), float(local[1])
    dist2 = max(x * x + y * y, 1e-6)
    sin_beta, cos_beta = 0.0, 1.0
    for _ in range(iterations):  # plain floats: this runs at every simulator step
        curvature = 2.0 * y * cos_beta / max(dist2 + x * length, 1e-6)
        sin_beta = min(max(curvature * length / 2.0, -0.99), 0.99)
        cos_beta = math.sqrt(1.0 - sin_beta**2)
    return sin_beta
