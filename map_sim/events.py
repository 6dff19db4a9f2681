"""One rule per event: collision, off-road, route progress, red light and why an episode ends.

The closed loop (``rollout``), the Gymnasium env (``envs``) and the metrics
(``metrics.facts`` / ``metrics.closed_loop``) all decide these with the functions below, so an
episode that ends "offroad" is off-road by the same test the ``offroad`` metric counts.

Off-road is an ego box corner more than ``OFFROAD_TOLERANCE_M`` outside the drivable area,
measured exactly on the map's polygons (not on a raster): the tolerance forgives the paint
width and highway-env's lane joints, and corners (not the centre) catch a box that has half
left the road while its centre is still on it.
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np
import shapely

from map_sim.geometry import box_corners, boxes_overlap
from map_sim.types import RoadMap, Route, WorldState

OFFROAD_TOLERANCE_M = 0.3
ROUTE_END_TOLERANCE_M = 1.0


class Termination(StrEnum):
    """Why an episode ended (its value is what episode records store)."""

    ROUTE_END = "route_end"
    COLLISION = "collision"
    OFFROAD = "offroad"
    TIME_LIMIT = "time_limit"
    BACKEND_ERROR = "backend_error"  # the simulator failed; decided by the closed loop, not here

    @property
    def terminates(self) -> bool:
        """Gymnasium's ``terminated`` (a terminal state) as opposed to ``truncated`` (cut
        short by the time limit or by a simulator failure)."""
        return self not in (Termination.TIME_LIMIT, Termination.BACKEND_ERROR)


def overlaps(ego_corners: np.ndarray, agent_corners: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(..., A) bool: the ego box (..., 1, 4, 2) overlaps agent box (..., A, 4, 2) in a valid slot."""
    return boxes_overlap(ego_corners, agent_corners) & valid


def ego_collides(world: WorldState) -> bool:
    """Whether the ego box overlaps any agent box in ``world`` (the rule of ``overlaps``)."""
    a, e = world.agents, world.ego
    # The separating-axis test on the ego's own two axes first, in the ego frame, against each
    # agent box's half-extents projected onto them: a car alongside or ahead in a queue is
    # separated on one of them, and only the agents left pay for the full polygon test.
    c, s = np.cos(e.heading), np.sin(e.heading)
    dx, dy = a.xy[:, 0] - e.x, a.xy[:, 1] - e.y
    turn = a.heading - e.heading
    along, across = np.abs(np.cos(turn)), np.abs(np.sin(turn))
    half_l, half_w = a.length / 2, a.width / 2
    near = (
        a.valid
        & (np.abs(dx * c + dy * s) <= e.length / 2 + along * half_l + across * half_w)
        & (np.abs(dy * c - dx * s) <= e.width / 2 + across * half_l + along * half_w)
    )
    if not near.any():
        return False
    others = box_corners(a.xy[near], a.heading[near], a.length[near], a.width[near])
    return bool(boxes_overlap(e.corners()[None], others).any())


def corner_offroad_m(road_map: RoadMap, corners: np.ndarray) -> np.ndarray:
    """(..., 4) distance (m) of each box corner (..., 4, 2) outside the drivable area, 0 inside.

    Corners inside (the usual case) are settled by a point-in-polygon test on the prepared
    polygon; only the others pay for an exact distance.
    """
    drivable = road_map.drivable
    shapely.prepare(drivable)  # idempotent; the RoadMap keeps the prepared geometry
    flat = np.asarray(corners, float).reshape(-1, 2)
    out = np.zeros(len(flat))
    outside = ~shapely.contains_xy(drivable, flat[:, 0], flat[:, 1])
    if outside.any():
        out[outside] = shapely.distance(drivable, shapely.points(flat[outside]))
    return out.reshape(np.shape(corners)[:-1])


def is_offroad(corner_distance_m: np.ndarray) -> np.ndarray:
    """(...) bool from (..., 4) corner distances: some corner beyond the tolerance."""
    return (np.asarray(corner_distance_m) > OFFROAD_TOLERANCE_M).any(-1)


def ego_offroad(world: WorldState, road_map: RoadMap) -> bool:
    """The off-road rule at one state."""
    e = world.ego
    return bool(is_offroad(corner_offroad_m(road_map, e.corners())))


def route_progress_m(route: Route, xy: np.ndarray) -> np.ndarray:
    """(N,) arc length (m) along the route of positions (N, 2), projected on its centreline.

    GEOS projects (``line_locate_point``): the closest point's arc length, the same numbers as
    ``geometry.project_to_polyline`` (tested), at a fifth of its cost on a 300-point route.
    """
    return shapely.line_locate_point(route.line, shapely.points(np.asarray(xy, float).reshape(-1, 2)))


def reached_route_end(route: Route, progress_m: float) -> bool:
    return progress_m >= route.length - ROUTE_END_TOLERANCE_M


def entered_red(world: WorldState) -> bool:
    """The ego entered a junction lane on red at this step (backends with signals set it)."""
    return bool(world.ego_entered_red)


def termination(
    world: WorldState, road_map: RoadMap, route: Route, time_limit_s: float, collisions_end: bool
) -> Termination | None:
    """Why the episode ends at ``world``, or None; checked in this order: collision (when
    collisions end episodes), off-road, route end, time limit."""
    if collisions_end and ego_collides(world):
        return Termination.COLLISION
    if ego_offroad(world, road_map):
        return Termination.OFFROAD
    if reached_route_end(route, float(route_progress_m(route, world.ego.xy)[0])):
        return Termination.ROUTE_END
    if world.time >= time_limit_s - 1e-9:
        return Termination.TIME_LIMIT
    return None
