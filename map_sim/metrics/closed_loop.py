"""Closed-loop metrics (``shared/spec/closed-loop-metrics.md``), one registered function each.

Every function maps EpisodeFacts (a lazily analysed EpisodeLog) to a float.
"""

from __future__ import annotations

import numpy as np

from map_sim import events
from map_sim.events import OFFROAD_TOLERANCE_M, Termination
from map_sim.metrics.facts import EpisodeFacts
from map_sim.metrics.registry import register

TTC_OK_S = 0.95
COMFORT_LIMITS = {  # nuPlan thresholds: (min, max)
    "accel_lon": (-4.05, 2.40),
    "accel_lat": (-4.89, 4.89),
    "yaw_accel": (-1.93, 1.93),
    "yaw_rate": (-0.95, 0.95),
    "jerk_lon": (-4.13, 4.13),
    "jerk": (-np.inf, 8.37),
}
DIRECTION_WINDOW_S = 1.0
DIRECTION_FULL_M, DIRECTION_HALF_M = 2.0, 6.0
OVERSPEED_NORM = 2.23  # m/s
PROGRESS_MIN = 0.2


@register("collision", "rate", "ego box intersects any agent box at any step")
def collision(f: EpisodeFacts) -> float:
    return float(f.overlap.any())


@register("at_fault_collision", "rate", "a first contact classified at fault (nuPlan rules)")
def at_fault_collision(f: EpisodeFacts) -> float:
    return float(any(c.at_fault for c in f.contacts))


@register("offroad", "rate", f"an ego corner more than {OFFROAD_TOLERANCE_M} m outside the drivable area")
def offroad(f: EpisodeFacts) -> float:
    return float(events.is_offroad(f.corner_offroad_m).any())


@register("route_completion", "mean", "furthest progress along the route / route length, in [0, 1]")
def route_completion(f: EpisodeFacts) -> float:
    length = f.log.context.route.length
    return float(np.clip(f.progress_m.max() / length, 0.0, 1.0)) if length > 0 else 0.0


@register("success", "rate", "reached the route end in time, no at-fault collision, no off-road")
def success(f: EpisodeFacts) -> float:
    reached = f.log.termination == Termination.ROUTE_END
    return float(reached and not at_fault_collision(f) and not offroad(f))


@register("min_ttc", "mean", "smallest time to collision (s, capped at 3) with agents ahead or crossing")
def min_ttc(f: EpisodeFacts) -> float:
    return f.min_ttc_s


@register("ttc_ok", "rate", f"min_ttc >= {TTC_OK_S} s")
def ttc_ok(f: EpisodeFacts) -> float:
    return float(f.min_ttc_s >= TTC_OK_S)


@register("comfort_ok", "rate", "every smoothed ego derivative within nuPlan's comfort limits")
def comfort_ok(f: EpisodeFacts) -> float:
    k = f.kinematics
    return float(all(((k[n] >= lo) & (k[n] <= hi)).all() for n, (lo, hi) in COMFORT_LIMITS.items()))


@register("direction_ok", "mean", "1 if against-flow travel in any 1 s window <= 2 m, 0.5 if <= 6 m, else 0")
def direction_ok(f: EpisodeFacts) -> float:
    e = f.log.ego
    if len(e) < 2:
        return 1.0
    step = np.diff(e[:, :2], axis=0)  # (T-1, 2): displacement from step t to t+1
    t_idx, seg = f.lane_pairs
    _, _, dirs, _ = f.road_map.lane_segments
    keep = t_idx >= 1
    t_idx, seg = t_idx[keep], seg[keep]
    # Along-flow displacement under the most favourable nearby lane (junction lanes overlap).
    best = np.full(len(step), -np.inf)
    np.maximum.at(best, t_idx - 1, (step[t_idx - 1] * dirs[seg]).sum(-1))
    against = np.where(np.isfinite(best), np.maximum(-best, 0.0), 0.0)  # no lane near: off-road's job
    w = max(1, int(round(DIRECTION_WINDOW_S / f.log.dt)))
    worst = float(np.convolve(against, np.ones(w))[: len(against)].max())
    return 1.0 if worst <= DIRECTION_FULL_M else 0.5 if worst <= DIRECTION_HALF_M else 0.0


@register("speed_ok", "mean", "max(0, 1 - ∫overspeed dt / (2.23 m/s × duration))")
def speed_ok(f: EpisodeFacts) -> float:
    e, dt = f.log.ego, f.log.dt
    duration = (len(e) - 1) * dt
    if duration <= 0:
        return 1.0
    t_idx, seg = f.lane_pairs
    _, _, _, owner = f.road_map.lane_segments
    lane_limit = np.array([lane.speed_limit for lane in f.road_map.lanes])
    # The most permissive nearby lane's limit; off every lane no limit is known.
    limit = np.full(len(e), -np.inf)
    np.maximum.at(limit, t_idx, lane_limit[owner[seg]])
    over = np.where(np.isfinite(limit), np.maximum(e[:, 3] - limit, 0.0), 0.0)
    return float(max(0.0, 1.0 - over[1:].sum() * dt / (OVERSPEED_NORM * duration)))


@register("red_light", "rate", "entered a junction lane on red (backends with signals)")
def red_light(f: EpisodeFacts) -> float:
    return float(any(events.entered_red(fr.world) for fr in f.log.frames))


def _latencies(f: EpisodeFacts) -> np.ndarray:
    return np.array([c.latency_ms for c in f.log.plan_calls])


@register("plan_latency_ms", "mean", "median planner wall time per call (ms)", timing=True)
def plan_latency_ms(f: EpisodeFacts) -> float:
    lat = _latencies(f)
    return float(np.median(lat)) if len(lat) else 0.0


@register("plan_latency_p95_ms", "mean", "95th-percentile planner wall time per call (ms)", timing=True)
def plan_latency_p95_ms(f: EpisodeFacts) -> float:
    lat = _latencies(f)
    return float(np.percentile(lat, 95)) if len(lat) else 0.0


@register("plan_over_budget", "mean", "planner calls slower than the run's budget (count)", timing=True)
def plan_over_budget(f: EpisodeFacts) -> float:
    return float((_latencies(f) > f.log.plan_budget_ms).sum())


@register("plan_invalid", "mean", "plans rejected (NaN, wrong shape) and replaced by the fallback (count)")
def plan_invalid(f: EpisodeFacts) -> float:
    return float(sum(c.invalid for c in f.log.plan_calls))


@register("score", "mean", "nuPlan-style composite closed-loop score in [0, 1]")
def score(f: EpisodeFacts) -> float:
    at_fault_mult = 0.0 if at_fault_collision(f) else 1.0
    offroad_mult = 0.0 if offroad(f) else 1.0
    progress = route_completion(f)
    progress_mult = 0.0 if progress < PROGRESS_MIN else 1.0
    weighted = (5 * progress + 5 * ttc_ok(f) + 4 * speed_ok(f) + 2 * comfort_ok(f)) / 16
    return at_fault_mult * offroad_mult * direction_ok(f) * progress_mult * weighted

