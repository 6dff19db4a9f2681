"""Hand-built fixtures: a straight one-lane road and episode logs with known answers."""

from __future__ import annotations

import numpy as np
import shapely

from map_sim.geometry import polyline_arclength
from map_sim.types import (
    COMMAND_FORWARD,
    Agents,
    Control,
    EgoState,
    EpisodeLog,
    Frame,
    Lane,
    Plan,
    PlanCall,
    RoadMap,
    Route,
    ScenarioContext,
    WorldState,
)

LANE_WIDTH = 4.0


def straight_road(x0: float = -50.0, x1: float = 150.0, speed_limit: float = 10.0) -> RoadMap:
    """One lane along +x from x0 to x1, centred on y = 0, 4 m wide."""
    centre = np.stack([np.linspace(x0, x1, int(x1 - x0) + 1), np.zeros(int(x1 - x0) + 1)], -1)
    poly = shapely.box(x0, -LANE_WIDTH / 2, x1, LANE_WIDTH / 2)
    lane = Lane("a->b:0", centre, LANE_WIDTH, speed_limit, poly)
    return RoadMap("test:straight", (lane,), poly, shapely.MultiLineString(), poly.boundary, ())


def straight_route(x0: float = 0.0, x1: float = 100.0) -> Route:
    line = np.stack([np.linspace(x0, x1, 11), np.zeros(11)], -1)
    return Route(("a->b:0",), line, polyline_arclength(line), COMMAND_FORWARD)


def agents_at(capacity: int, rows: list[tuple]) -> Agents:
    """Agents from rows (slot, id, x, y, heading, speed), 5 × 2 m boxes."""
    a = Agents.empty(capacity)
    for slot, agent_id, x, y, h, v in rows:
        a.ids[slot] = agent_id
        a.xy[slot] = (x, y)
        a.heading[slot] = h
        a.speed[slot] = v
        a.length[slot], a.width[slot] = 5.0, 2.0
        a.valid[slot] = True
    return a


def make_log(
    ego: np.ndarray,
    agents: list[list[tuple]] | None = None,
    dt: float = 0.1,
    road_map: RoadMap | None = None,
    route: Route | None = None,
    termination: str = "time_limit",
    plan_calls: dict[int, PlanCall] | None = None,
    capacity: int = 4,
) -> EpisodeLog:
    """A log from ego rows (x, y, heading, speed) per step and agent rows per step."""
    ego = np.asarray(ego, float)
    agents = agents or [[] for _ in ego]
    plan_calls = plan_calls or {}
    frames = []
    for t, (row, rows) in enumerate(zip(ego, agents)):
        world = WorldState(t * dt, t, EgoState(*row), agents_at(capacity, rows))
        frames.append(Frame(world, None if t == 0 else Control(0.0, 0.0), plan_calls.get(t)))
    ctx = ScenarioContext("test-v1", 0, road_map or straight_road(), route or straight_route(), dt, 100.0)
    return EpisodeLog(ctx, "test", tuple(frames), termination)


def constant_speed(x0: float, v: float, steps: int, dt: float = 0.1, y: float = 0.0, heading: float = 0.0) -> np.ndarray:
    """Ego rows moving along ``heading`` at speed v from (x0, y)."""
    t = np.arange(steps) * dt
    return np.stack(
        [x0 + v * t * np.cos(heading), y + v * t * np.sin(heading), np.full(steps, heading), np.full(steps, v)], -1
    )


def plan_call(latency_ms: float, invalid: bool = False) -> PlanCall:
    return PlanCall(Plan(np.zeros((10, 2))), latency_ms, invalid, "nan" if invalid else "")
