"""Log replay: drive the future the log's ego drove (``spd-replay`` scenarios only).

Its plan is the logged ego's positions 0.5 … 5 s ahead of now, held at the log's last pose,
along the logged path (the route) and never behind the ego: the tracker cannot reverse, and
lagging a braking log by a metre (it does, by the P law of its speed control) would otherwise
turn "stay where the log stopped" into a waypoint behind, which it reads as a speed to drive
at. The tracker then drives the ego along the log. With non-reactive agents an exported expert
episode replayed this way is meant to reproduce itself (no collision, its route completed):
the end-to-end check of the SPD reader, the tracks, the replay backend and the tracker
together. It does not always yet: under a constant deceleration the tracker's speed law
settles about 1.1 s² × a behind or ahead of a plan it is not re-anchored to, so the replayed
ego stops up to ~0.6 m past where the logged one stopped (README, "Closed loop on SPD
replays").
"""

from __future__ import annotations

import numpy as np

from map_sim.geometry import interpolate_polyline, project_to_polyline, to_local
from map_sim.types import PLAN_TIMES, Observation, Plan


HOLD_M = 0.5  # a log advancing less than this over the horizon stands (waypoints at the ego:
# points on the route beside an ego off it by a few tenths would be crept towards)


class LogReplayPolicy:
    """Privileged: reads the logged ego from the scenario context."""

    name = "log-replay"
    needs_privileged = True

    def reset(self, seed: int) -> None:
        pass

    def act(self, observation: Observation) -> Plan:
        priv = observation.privileged
        logged = priv.context.logged_ego if priv is not None else None
        if logged is None:
            scenario = priv.context.scenario_id if priv is not None else "this scenario"
            raise ValueError(f"log-replay drives a replayed log's ego; {scenario} has no log (use --scenario spd-replay)")
        ego, route = priv.world.ego, priv.context.route
        s_log = project_to_polyline(logged.xy_at(priv.world.time + PLAN_TIMES), route.centreline, route.s)[0]
        s_ego = project_to_polyline(ego.xy[None], route.centreline, route.s)[0]
        target = np.clip(s_log, s_ego, route.length)
        if target[-1] - s_ego[0] < HOLD_M:  # the log stands: so does the ego, where it is
            return Plan(np.zeros((len(PLAN_TIMES), 2)))
        future = interpolate_polyline(route.centreline, route.s, target)
        return Plan(to_local(future, ego.xy, ego.heading))
