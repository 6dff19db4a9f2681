"""Privileged expert: follows the route and yields to predicted conflicts.

It is the demonstrator learned planners imitate. Each call it samples longitudinal profiles
along the route centreline (from hard braking to accelerating, each capped by a curvature-
and speed-limit-aware speed profile), predicts every agent at constant speed along every lane
sequence it may take (``prediction.py``), and keeps the fastest profile whose inflated
ego box stays clear of every predicted agent box over the check horizon. A plain IDM driver
crashes in 25–30 % of intersection episodes because it never looks at crossing traffic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from map_sim.geometry import (
    box_corners,
    boxes_overlap,
    interpolate_polyline,
    polyline_heading,
    project_to_polyline,
    to_local,
)
from map_sim.observe.signals import STOP_LIGHTS  # the expert stops for these (amber only where it comfortably can)
from policies.baselines.prediction import LaneGraph, conflict_zones, predict_boxes
from map_sim.types import AGENT_VEHICLE, PLAN_DT, PLAN_STEPS, Observation, Plan, Route, ScenarioContext


STANDING_M_S = 0.2  # a pedestrian slower than this stands
# The ego goes on amber only if it reaches the line within this: the shortest amber phase of
# the SUMO maps (3 s) less 0.5 s of the tracker's lag behind the plan.
GO_ON_AMBER_S = 2.5
HOLD_M = 0.5  # a plan advancing less than this along the route is a stop where the ego stands
START_M_S = 1.0  # ExpertConfig.commit_horizon_s: a start is chosen slower than this
COMMIT_GO_M = 5.0  # ... by a plan going at least this far in its horizon
COMMITTED_TO_M_S = 3.0  # ... and held until the ego is this fast


@dataclass(frozen=True)
class ExpertConfig:
    """accels: candidate accelerations m/s²; lateral_accel_max and brake_comfort (m/s²) shape
    the speed cap; check_horizon_s the conflict horizon; margins in m (front grows with speed);
    stop_gap_m: where to stop before a conflict zone; zone_tolerance_m: how far the front may
    reach into a zone (which starts CONFLICT_DISTANCE_M before the crossing lane) and still stop;
    signal_gap_m: where the front stops before a stop line for a signal (the line itself must
    not be crossed; 2 m was chosen when the tracker overshot stops by ~1.4 m, and kept);
    commit_horizon_s: once the expert has chosen to start from standing (slower than
    START_M_S, its plan going at least COMMIT_GO_M), it keeps going while a plan is clear for
    this long rather than for check_horizon_s, until the ego is moving (COMMITTED_TO_M_S);
    None: no commitment (every call decides afresh)."""

    accels: tuple[float, ...] = (2.0, 1.0, 0.0, -1.0, -2.0, -3.5, -5.0, -8.0)
    lateral_accel_max: float = 2.5
    brake_comfort: float = 2.0
    brake_max: float = 8.0
    check_horizon_s: float = 5.0
    stop_gap_m: float = 1.0
    zone_tolerance_m: float = 2.0
    signal_gap_m: float = 2.0
    step_s: float = 0.1
    front_margin_m: float = 1.5
    front_margin_s: float = 0.8
    side_margin_m: float = 0.4
    agent_margin_m: float = 0.5
    commit_horizon_s: float | None = None


def lane_starts(road_map, route: Route) -> dict[str, float]:
    """Route arc length (m) at which each of the route's lanes after the first begins."""
    lanes = {lane.id: lane for lane in road_map.lanes}
    ids = [i for i in route.lane_ids[1:] if i in lanes]
    if not ids:
        return {}
    starts = np.array([lanes[i].centreline[0] for i in ids])
    return dict(zip(ids, project_to_polyline(starts, route.centreline, route.s)[0].tolist()))


def route_curvature(route: Route) -> np.ndarray:
    """Signed curvature (N,) 1/m at the route samples, positive turning left (per sample, noisy)."""
    heading = polyline_heading(route.centreline, route.s, route.s)
    ds = np.maximum(np.gradient(route.s), 1e-6)
    return np.gradient(np.unwrap(heading)) / ds


def smoothed(values: np.ndarray) -> np.ndarray:
    """Running mean over 5 route samples (~5 m): sampled arcs have noisy per-sample curvature."""
    return np.convolve(values, np.ones(5) / 5, mode="same")


def speed_cap(
    route: Route, curvature: np.ndarray, speed_limit: float, lateral_accel_max: float, brake: float
) -> np.ndarray:
    """Speed cap (N,) m/s at the route samples from its signed curvature (N,) 1/m and the
    speed limit, braked into ahead."""
    cap = np.minimum(speed_limit, np.sqrt(lateral_accel_max / np.maximum(smoothed(np.abs(curvature)), 1e-6)))
    # Backward pass: never faster than what can brake down to the cap ahead at `brake`.
    for k in range(len(cap) - 2, -1, -1):
        cap[k] = min(cap[k], np.sqrt(cap[k + 1] ** 2 + 2 * brake * (route.s[k + 1] - route.s[k])))
    return cap


class ExpertPolicy:
    """Route-following, conflict-aware privileged expert (see module docstring)."""

    name = "expert"
    needs_privileged = True

    def __init__(self, config: ExpertConfig | None = None) -> None:
        self.config = config or ExpertConfig()
        self.reset(0)

    def reset(self, seed: int) -> None:
        self._route_for: tuple[str, int] | None = None
        self._signal_decisions: dict[str, str] = {}  # route lane -> "stop" | "go" this phase
        self._graph_for = ""
        self._graph: LaneGraph | None = None
        self._committed = False

    def _route_info(self, ctx: ScenarioContext) -> tuple[np.ndarray, list[tuple[float, float]]]:
        """Speed cap along the route and its conflict zones, computed once per episode."""
        key = (ctx.scenario_id, ctx.seed)
        if self._route_for != key:
            limits = {lane.id: lane.speed_limit for lane in ctx.road_map.lanes}
            limit = min((limits.get(i, np.inf) for i in ctx.route.lane_ids), default=np.inf)
            limit = limit if np.isfinite(limit) else 10.0
            cfg = self.config
            curvature = route_curvature(ctx.route)
            self._cap = speed_cap(ctx.route, curvature, limit, cfg.lateral_accel_max, cfg.brake_comfort)
            self._curvature = smoothed(curvature)
            self._zones = conflict_zones(ctx.road_map, ctx.route)
            self._lane_starts = lane_starts(ctx.road_map, ctx.route)
            self._route_for = key
        return self._cap, self._zones

    def act(self, observation: Observation) -> Plan:
        priv = observation.privileged
        if priv is None:
            raise ValueError("expert needs privileged observations")
        cfg, world, route = self.config, priv.world, priv.context.route
        ego = world.ego
        cap, zones = self._route_info(priv.context)
        s0 = float(project_to_polyline(ego.xy[None], route.centreline, route.s)[0][0])
        half = ego.length / 2

        # Candidates: one per acceleration, plus stopping at the next conflict zone's entry.
        accels = list(cfg.accels)
        envelopes = [np.inf] * len(accels)
        # A zone the front has entered by at most zone_tolerance_m can still be stopped for.
        ahead = [z for z in zones if s0 + half < z[0] + cfg.zone_tolerance_m]
        if ahead:
            accels.append(cfg.accels[1])
            envelopes.append(max(s0, ahead[0][0] - half - cfg.stop_gap_m))
        accels_arr, stop_at = np.array(accels), np.array(envelopes)
        light = self._signal_stop(world, route, s0)
        if light is not None:  # every candidate stops short of the line
            stop_at = np.minimum(stop_at, max(s0, light - half - cfg.signal_gap_m))
        n_steps = int(round(PLAN_STEPS * PLAN_DT / cfg.step_s))
        s = np.zeros((len(accels_arr), n_steps + 1))
        v = np.full(len(accels_arr), ego.speed)
        s[:, 0] = s0
        for k in range(n_steps):
            v_cap = np.interp(s[:, k], route.s, cap, right=cap[-1])
            # Speed from which the stop point is still reachable braking at brake_comfort.
            v_stop = np.sqrt(2 * cfg.brake_comfort * np.clip(stop_at - s[:, k], 0.0, None))
            v_max = np.minimum(np.maximum(v_cap, 0.0), v_stop)
            v = np.clip(v + accels_arr * cfg.step_s, 0.0, np.maximum(v_max, v - cfg.brake_max * cfg.step_s))
            s[:, k + 1] = s[:, k] + v * cfg.step_s
        s = np.minimum(s, np.where(np.isfinite(stop_at), stop_at, np.inf)[:, None].clip(min=s0))

        first_conflict = self._first_conflict(s, route, world, priv.context.road_map)
        end_speed = (s[:, -1] - s[:, -2]) / cfg.step_s
        # Ending the horizon stopped with the front inside a conflict zone blocks crossing traffic.
        blocking = np.array(
            [any(lo + cfg.zone_tolerance_m < se + half and se - half < hi for lo, hi in zones) for se in s[:, -1]]
        ) & (end_speed < 0.5)
        # Entering a zone not yet entered is done decisively, accelerating: a plan that drifts in
        # at constant speed or braking (a crawl) is clear for 5 s only because it is slow, and
        # once in, the ego can neither stop nor clear the junction in time.
        # (``ahead`` holds only zones the front has not yet entered beyond zone_tolerance_m.)
        entering = np.zeros(len(s), dtype=bool)
        if ahead:
            entering = (s[:, -1] + half > ahead[0][0] + cfg.zone_tolerance_m) & (accels_arr < cfg.accels[1])
        committed = self._committed and cfg.commit_horizon_s is not None and ego.speed < COMMITTED_TO_M_S
        horizon = cfg.commit_horizon_s if committed else cfg.check_horizon_s
        acceptable = (first_conflict > horizon) & ~blocking & ~entering
        if acceptable.any():
            best = int(np.flatnonzero(acceptable)[np.argmax(s[acceptable, -1])])
        else:  # everything conflicts: delay contact as long as possible, then brake hardest
            best = int(np.lexsort((accels_arr, -first_conflict))[0])

        t_idx = np.arange(1, PLAN_STEPS + 1) * int(round(PLAN_DT / cfg.step_s))
        advance = s[best, t_idx[-1]] - s0
        self._committed = advance >= COMMIT_GO_M and (committed or ego.speed < START_M_S)
        if advance < HOLD_M:
            # Stopping where it stands. Centreline points would sit off the ego by its lateral
            # offset, and the tracker would creep towards them at every replan (0.3 m/s seen:
            # a car "waiting" at a roundabout entry rolled into the ring).
            waypoints = np.zeros((PLAN_STEPS, 2))
        else:
            pts = interpolate_polyline(route.centreline, route.s, s[best, t_idx])
            waypoints = to_local(pts, ego.xy, ego.heading)
        return Plan(
            waypoints,
            info={
                "accel": float(accels_arr[best]),
                "stop_line": bool(np.isfinite(stop_at[best])),
                "first_conflict_s": float(first_conflict[best]),
            },
        )

    def _signal_stop(self, world, route: Route, s0: float) -> float | None:
        """Route arc length (m) of the stop line the ego, at route arc length ``s0``, must stop at
        for a signal, or None.

        Decided once per red or amber phase of a route lane, then kept (a decision revised
        every replan flips between braking and going and ends in the junction on red): stop
        for red where braking at ``brake_max`` ends at most ``zone_tolerance_m`` past the line,
        for amber where ``brake_comfort`` does, or where ``brake_max`` does and the ego, held
        to its speed cap, would not reach the line within ``GO_ON_AMBER_S``; otherwise go on and
        clear the junction."""
        cfg, speed = self.config, world.ego.speed
        front_s = s0 + world.ego.length / 2
        for lane, light in world.signals:
            line = self._lane_starts.get(lane)
            if line is None:
                continue
            if light not in STOP_LIGHTS:  # green (or off): any earlier decision lapses
                self._signal_decisions.pop(lane, None)
                continue
            decision = self._signal_decisions.get(lane)
            if decision is None or (decision == "go" and light in "rRu" and front_s < line):
                room = line - front_s + cfg.zone_tolerance_m
                amber = light in "yY"
                # Going on amber assumes the line is crossed before red; a turn's speed cap can
                # slow the ego so that it reaches the line just as red comes (seen in SUMO).
                late = amber and self._time_to(route, s0, line - front_s, speed) > GO_ON_AMBER_S
                brake = cfg.brake_comfort if amber and not late else cfg.brake_max
                decision = "stop" if room >= 0 and speed**2 / (2 * brake) <= room else "go"
                self._signal_decisions[lane] = decision
            if decision == "stop":
                return line
        return None

    def _time_to(self, route: Route, s0: float, distance: float, speed: float) -> float:
        """Time (s) for the ego at route arc length ``s0`` m and ``speed`` m/s to advance
        ``distance`` m, accelerating at the hardest candidate rate but held to the route's speed
        cap; inf if not within 10 s."""
        cfg, s, v = self.config, s0, speed
        for k in range(int(10.0 / cfg.step_s)):
            if s - s0 >= distance:
                return k * cfg.step_s
            v = min(v + cfg.accels[0] * cfg.step_s, float(np.interp(s, route.s, self._cap)))
            s += v * cfg.step_s
        return np.inf

    def _first_conflict(self, s: np.ndarray, route: Route, world, road_map) -> np.ndarray:
        """(C,) time (s) of the first predicted overlap of each candidate; inf if none."""
        cfg = self.config
        agents = world.agents
        n_check = int(round(cfg.check_horizon_s / cfg.step_s))
        t = np.arange(1, n_check + 1) * cfg.step_s  # (K,)
        if not agents.valid.any():
            return np.full(len(s), np.inf)
        if self._graph_for != road_map.map_id:
            self._graph, self._graph_for = LaneGraph.from_map(road_map), road_map.map_id
        # A pedestrian standing still (at a kerb, waiting for its signal) is passed as close as
        # the boxes allow: with margins, one waiting at a crossing's start, whose position SUMO
        # reports just inside the lane edge, would hold the ego forever.
        standing = (agents.kind != AGENT_VEHICLE) & (agents.speed < STANDING_M_S)  # (A,)
        margin = np.where(standing, 0.0, cfg.agent_margin_m)
        agent_boxes, owner = predict_boxes(road_map, self._graph, agents, t, margin)  # (K, M, 4, 2)

        # Ego along each candidate: (C, K) poses, box pushed forward by a speed-dependent margin.
        ss = s[:, 1 : n_check + 1]
        flat = ss.ravel()
        centre = interpolate_polyline(route.centreline, route.s, flat).reshape(*ss.shape, 2)
        ego_heading = polyline_heading(route.centreline, route.s, flat).reshape(ss.shape)
        speed = np.diff(s[:, : n_check + 1], axis=1) / cfg.step_s
        front = cfg.front_margin_m + cfg.front_margin_s * speed
        ahead = centre + np.stack([np.cos(ego_heading), np.sin(ego_heading)], -1) * (front / 2)[..., None]
        ego_boxes = box_corners(
            ahead, ego_heading, world.ego.length + front, np.full(ss.shape, world.ego.width + cfg.side_margin_m)
        )  # (C, K, 4, 2)

        # Agents already overlapping the ego now (a crash in progress) would block every plan.
        e = world.ego
        touching = boxes_overlap(e.corners()[None], agents.corners())
        bare = standing[owner]  # (M,) hypotheses checked against the ego's bare box
        hit = np.zeros((*ss.shape, len(owner)), dtype=bool)  # (C, K, M)
        hit[..., ~bare] = boxes_overlap(ego_boxes[:, :, None], agent_boxes[None][:, :, ~bare])
        if bare.any():
            # With no margin, a few tenths of a metre decide: the ego's box is placed where the
            # ego is, off the centreline by its present lateral error, and widened on the inside
            # of a turn by its off-tracking: the bicycle's reference is the box centre, its rear
            # axle the box's rear, which runs L²κ/8 inside the centre's path (0.35 m for a 5 m
            # box on a 9 m radius).
            lateral = project_to_polyline(e.xy[None], route.centreline, route.s)[1][0]
            left = np.stack([-np.sin(ego_heading), np.cos(ego_heading)], -1)
            kappa = np.interp(flat, route.s, self._curvature).reshape(ss.shape)
            cut = e.length**2 * np.abs(kappa) / 8
            offset = lateral + np.sign(kappa) * cut / 2
            ego_bare = box_corners(centre + offset[..., None] * left, ego_heading, e.length, e.width + cut)
            hit[..., bare] = boxes_overlap(ego_bare[:, :, None], agent_boxes[None][:, :, bare])
        hit &= ~touching[owner]
        any_hit = hit.any(-1)  # (C, K)
        return np.where(any_hit.any(1), t[np.argmax(any_hit, axis=1)], np.inf)


COMMIT_HORIZON_S = 3.0  # chosen on dev: the committed expert drives dev 150 as the expert does (README)


class CommittedExpertPolicy(ExpertPolicy):
    """The expert with ``commit_horizon_s`` = COMMIT_HORIZON_S: once it starts from standing it
    keeps going while a plan is clear for 3 s. As a DAgger labeller its labels at a learner's
    stalls flip between go and stay half as often (README, "Where the shipped map loses its routes")."""

    name = "expert-commit"

    def __init__(self, config: ExpertConfig | None = None) -> None:
        super().__init__(config or ExpertConfig(commit_horizon_s=COMMIT_HORIZON_S))
