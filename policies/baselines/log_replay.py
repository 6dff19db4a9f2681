"""Log replay: drive the future the log's ego drove (``spd-replay`` scenarios only).

With non-reactive agents an exported expert episode replayed this way must reproduce itself
(no collision, its route completed): the end-to-end check of the SPD reader, the tracks, the
replay backend and the tracker together. The expert left as little as 0.3 m to crossing
traffic, so "along the log" has to mean within a few centimetres, and plain waypoints on the
log do not get there: the tracker's speed law (``control.track``: a P term on speed, a
distance term, no acceleration feed-forward) settles about a metre behind a plan that brakes
at 2 m/s², and its pure pursuit, looking at least 3 m ahead, turns into a bend early and cuts
it by a few tenths (the logged path is already the tracker's cut of the expert's plans).

So the plan is made for the tracker. Its first two waypoints, the only ones the tracker reads
before the next plan, and the offset across the logged path of the rest (the pure pursuit looks that
far), are solved for such that the tracked ego is where the log was, heading and as fast as it
was, one plan interval on: damped Gauss-Newton steps through a simulation of the tracker and
the ego's motion (``control.track``, ``kinematics.bicycle_step``, as the replay backend runs
them), from the log's own waypoints with the rest offset so that the pursuit turns as the log
turns next (``LogPlanner.start``), and once more from a hard-braking start where that fit stays
off by more than ``FIT_M``. Where the log stands still the plan is to stand still (a waypoint
beside a standing ego would be read as distance to drive, and it would creep). Past the log's
end the logged ego is continued at its last speed: the expert was still driving when its
episode ended at its route's end.

Measured on exported expert episodes (150 of intersection-v2, 24 of roundabout-v2, 8 of
sumo-intersection, dev seeds 100100 on, in both agent modes): every route completed, no
collision, the ego 3 cm from the logged ego on average and never more than 0.3 m. Each part
answers a dev failure: a slow log about to turn saturated the wheel (an at-fault contact),
hard stops overshot by half a metre, and positions past the log's end all projected onto
its last point (a plan to stop where the log drove on).
"""

from __future__ import annotations

import numpy as np

from map_sim.control import TrackerConfig, WorldPlan, track
from map_sim.dair.replay import driven_path
from map_sim.geometry import interpolate_polyline, polyline_arclength, project_to_polyline, to_local
from map_sim.kinematics import bicycle_step
from map_sim.types import PLAN_DT, PLAN_TIMES, EgoState, LoggedEgo, Observation, Plan, Route

TRACKER = TrackerConfig()  # the closed loop's default tracker, which the plan is made for
SIM_DT = 0.1  # the simulator step the tracker runs at (RunConfig's default 10 Hz)
STEPS = int(round(PLAN_DT / SIM_DT))
HOLD_M = 0.02  # a log ahead by less than this one plan interval on stands: so does the ego
SPEED_BASE_S = 0.6  # the time base (s) of the goal speed's difference
HEADING_M = 2.0  # metres of position error that weigh as much as one radian of heading
NEWTON_STEPS, EPS_M, STEP_MAX_M = 4, 0.01, 1.0
FIT_M = 0.03  # a fit further off than this is tried again from a hard-braking start
# The search's box: waypoints ahead of the ego (a distance clamped behind it has no gradient to
# leave by), offsets of at most a metre (the ego is centimetres from the log: a plan a metre
# beside it is the search running away, as it did where a stop could not be matched).
PARAMS_MIN, PARAMS_MAX = np.array([0.0, 0.0, -1.0, -1.0, -1.0]), np.array([np.inf, np.inf, 1.0, 1.0, 1.0])
CONTINUED_M = 200.0  # how far the logged path runs on past the log's end
DAMPINGS = (1e-4, 1e-2, 1.0)


def continued(logged: LoggedEgo, times: np.ndarray) -> np.ndarray:
    """Logged positions (N, 2) at ``times`` (N,) s, continued past the log's end at its last
    speed and heading (held there, the ego would brake for it)."""
    beyond = np.maximum(times - logged.times[-1], 0.0)[:, None]
    heading = logged.heading[-1]
    return logged.xy_at(times) + beyond * logged.speed[-1] * np.array([np.cos(heading), np.sin(heading)])


class LogPlanner:
    """The plan for one call: the logged path (a Route), the ego, the log's later waypoints (world) and the
    goal (x m, y m, heading·HEADING_M m, speed m/s) one plan interval on."""

    def __init__(self, route: Route, ego: EgoState, s_ego: float, s_later: np.ndarray, goal: np.ndarray) -> None:
        self.route, self.ego, self.s_ego, self.s_later, self.goal = route, ego, s_ego, s_later, goal
        # How far ahead of the ego the tracker can look within one plan interval: the
        # distance it drives plus its pursuit's lookahead, at the faster of now and the goal.
        fastest = max(ego.speed, float(goal[3])) + 1.0
        self.reach = fastest * PLAN_DT + float(TRACKER.lookahead_m(fastest))

    def waypoints(self, params: np.ndarray) -> np.ndarray:
        """World waypoints (len(PLAN_TIMES), 2) for ``params`` = (s1, s2 m ahead of the ego,
        l1, l2 m left of the logged path, l3 m/m): the first at s1 and l1, the second at s2 and
        the rest at the log's distances, l2 + l3·(s − s2) to the left up to the first waypoint
        past the tracker's reach this interval (its pure pursuit looks at them), on the log
        beyond (the tracker never reads them, and open-loop scoring does)."""
        ahead = np.maximum.accumulate(np.maximum(params[:2], 0.0))  # never behind: the tracker cannot reverse
        s = np.concatenate([self.s_ego + ahead, self.s_later])
        tangent = self.along(s + 0.5) - self.along(s - 0.5)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
        left = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
        offset = np.where(np.arange(len(s)) == 0, params[2], params[3] + params[4] * (s - s[1]))
        past = np.flatnonzero(s - self.s_ego >= self.reach)
        if len(past):
            offset[past[0] + 1 :] = 0.0
        return self.along(s) + left * offset[:, None]

    def along(self, s: np.ndarray) -> np.ndarray:
        """Points (N, 2) at arc lengths ``s`` (N,) m on the logged path."""
        return interpolate_polyline(self.route.centreline, self.route.s, np.clip(s, 0.0, self.route.length))

    def residual(self, params: np.ndarray) -> np.ndarray:
        """The tracked ego's state one plan interval on, minus the goal (4,)."""
        waypoints = self.waypoints(params)
        plan = WorldPlan.from_plan(Plan(to_local(waypoints, self.ego.xy, self.ego.heading)), self.ego, 0.0)
        state = self.ego
        for k in range(STEPS):
            state = bicycle_step(state, track(plan, state, k * SIM_DT, TRACKER), SIM_DT)
        return np.array([state.x, state.y, state.heading * HEADING_M, state.speed]) - self.goal

    def start(self, s_ahead: np.ndarray) -> np.ndarray:
        """Initial ``params`` from the log's own distances ``s_ahead`` (2,) m: on the log, but
        for an offset of the rest that turns the pure pursuit as the log turns next.

        The pursuit aims at the plan's point a lookahead (>= 3 m) ahead. Where the log is slow
        that point lies seconds ahead, where the log may turn hard while it now holds its
        heading: aimed there, the wheel is at its stop, and a saturated wheel gives the search
        no gradient to leave by. So the rest of the plan starts offset such that the aim point
        lies on the arc of the log's curvature over the next interval (pure pursuit steers the
        curvature 2y/d² of a point y across at d ahead)."""
        params = np.clip([*s_ahead, 0.0, 0.0, 0.0], PARAMS_MIN, PARAMS_MAX)
        ego = self.ego
        lookahead = float(TRACKER.lookahead_m(ego.speed))
        moved = float(np.linalg.norm(self.goal[:2] - ego.xy))
        if moved < 1e-3:
            return params
        curvature = (self.goal[2] / HEADING_M - ego.heading) / moved
        aim = to_local(self.along(np.array([self.s_ego + lookahead])), ego.xy, ego.heading)[0]
        wanted = curvature * lookahead**2 / 2
        params[4] = (wanted - aim[1]) / max(lookahead - s_ahead[1], 0.5)
        return np.clip(params, PARAMS_MIN, PARAMS_MAX)

    def solve(self, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``params`` improved by damped Gauss-Newton steps (finite-difference Jacobian, kept
        inside PARAMS_MIN..PARAMS_MAX), each the best of a few dampings and kept only where it
        lowers the squared residual; with the residual it leaves."""
        residual = self.residual(params)
        for _ in range(NEWTON_STEPS):
            if np.abs(residual).max() < 1e-3:
                break
            jac = np.stack([(self.residual(params + EPS_M * e) - residual) / EPS_M for e in np.eye(len(params))], 1)
            best = params, residual
            for damping in DAMPINGS:
                step = np.linalg.solve(jac.T @ jac + damping * np.eye(len(params)), -jac.T @ residual)
                step *= min(1.0, STEP_MAX_M / max(np.abs(step).max(), 1e-12))
                trial = np.clip(params + step, PARAMS_MIN, PARAMS_MAX)
                trial_residual = self.residual(trial)
                if trial_residual @ trial_residual < best[1] @ best[1]:
                    best = trial, trial_residual
            if best[0] is params:
                break
            params, residual = best
        return params, residual


class LogReplayPolicy:
    """Privileged: reads the logged ego from the scenario context (see module docstring)."""

    name = "log-replay"
    needs_privileged = True

    def __init__(self) -> None:
        self._path_for: LoggedEgo | None = None

    def reset(self, seed: int) -> None:
        pass

    def logged_path(self, logged: LoggedEgo) -> Route:
        """The path the log drove (the plan's frame: distance along it, offset across it),
        built once per log; the scenario's route is the lanes', not this."""
        if self._path_for is not logged:
            # Continued past the log's end as ``continued`` continues it, so that positions
            # there still have their own distance along the path (clamped to its end, they
            # would all be one point, a plan to stop where the log drove on).
            end, heading = logged.xy[-1], float(logged.heading[-1])
            beyond = end + CONTINUED_M * np.array([np.cos(heading), np.sin(heading)])
            line = np.concatenate([driven_path(logged.xy, float(logged.heading[0])), [end, beyond]])
            line = line[np.concatenate([[True], np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-6])]
            self._path, self._path_for = Route((), line, polyline_arclength(line), 0), logged
        return self._path

    def act(self, observation: Observation) -> Plan:
        priv = observation.privileged
        logged = priv.context.logged_ego if priv is not None else None
        if logged is None:
            scenario = priv.context.scenario_id if priv is not None else "this scenario"
            raise ValueError(f"log-replay drives a replayed log's ego; {scenario} has no log (use --scenario spd-replay)")
        ego, path, now = priv.world.ego, self.logged_path(logged), priv.world.time
        on_path = lambda xy: project_to_polyline(xy, path.centreline, path.s)[0]  # noqa: E731
        s_ego = float(on_path(ego.xy[None])[0])
        future = continued(logged, now + PLAN_TIMES)
        t = now + PLAN_DT
        heading = np.interp(t, logged.times, np.unwrap(logged.heading))
        heading += 2 * np.pi * np.round((ego.heading - heading) / (2 * np.pi))  # the ego's turn count
        # The speed the ego needs then is the log's next step (the bicycle moves at the old
        # speed), measured over a longer base centred on it: positions interpolated over the
        # log's jittered timestamps are off by centimetres, a 0.1 s difference of them by 5 %.
        here, behind, ahead = continued(logged, t + np.array([0.0, SIM_DT / 2 - SPEED_BASE_S / 2, SIM_DT / 2 + SPEED_BASE_S / 2]))
        speed = float(np.linalg.norm(ahead - behind)) / SPEED_BASE_S
        goal = np.array([*here, heading * HEADING_M, speed])
        goal_s = float(on_path(here[None])[0]) - s_ego
        if goal_s < HOLD_M:  # the log stands here, or is behind: so does the ego, where it is
            return Plan(np.zeros((len(PLAN_TIMES), 2)))
        s_future = on_path(future) - s_ego
        planner = LogPlanner(path, ego, s_ego, s_ego + s_future[2:], goal)
        params, residual = planner.solve(planner.start(s_future[:2]))
        if np.abs(residual).max() > FIT_M:  # e.g. a hard stop the log's own distances cannot reach
            retry, retry_residual = planner.solve(planner.start(np.zeros(2)))
            if retry_residual @ retry_residual < residual @ residual:
                params = retry
        return Plan(to_local(planner.waypoints(params), ego.xy, ego.heading))
