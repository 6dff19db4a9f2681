"""Map-based multi-hypothesis prediction for the privileged expert.

Each vehicle is matched to the lane it drives on; it is then predicted at constant speed along
every lane sequence that leaves it (a car approaching a junction may go any way), or at
constant velocity when no lane matches. Pedestrians are predicted at constant velocity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from map_sim.geometry import box_corners, interpolate_polyline, polyline_arclength, polyline_heading, project_to_polyline
from map_sim.types import AGENT_VEHICLE, Agents, RoadMap

MATCH_DISTANCE_M = 2.5
MATCH_MIN_COS = 0.7


@dataclass(frozen=True)
class LaneGraph:
    """Successors of each lane of a map, as lane indices (from ``Lane.successors``)."""

    successors: tuple[tuple[int, ...], ...]

    @classmethod
    def from_map(cls, road_map: RoadMap) -> LaneGraph:
        index = {lane.id: k for k, lane in enumerate(road_map.lanes)}
        return cls(tuple(tuple(index[i] for i in lane.successors if i in index) for lane in road_map.lanes))


def match_lanes(road_map: RoadMap, xy: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Lane index (A,) each agent drives on, -1 where none is near and aligned."""
    starts, _, dirs, owner = road_map.lane_segments
    pts_idx, seg_idx = road_map.segment_tree.query(
        shapely.points(xy), predicate="dwithin", distance=MATCH_DISTANCE_M
    )
    out = np.full(len(xy), -1)
    if len(pts_idx) == 0:
        return out
    h = np.stack([np.cos(heading), np.sin(heading)], -1)
    cos = (dirs[seg_idx] * h[pts_idx]).sum(-1)
    rel = xy[pts_idx] - starts[seg_idx]
    along = np.clip((rel * dirs[seg_idx]).sum(-1), 0, None)
    dist = np.linalg.norm(rel - along[:, None] * dirs[seg_idx], axis=1)
    score = np.where(cos >= MATCH_MIN_COS, dist - cos, np.inf)  # near and aligned
    order = np.lexsort((score, pts_idx))
    first = np.ones(len(order), bool)
    first[1:] = pts_idx[order][1:] != pts_idx[order][:-1]
    best = order[first]
    ok = np.isfinite(score[best])
    out[pts_idx[best][ok]] = owner[seg_idx[best][ok]]
    return out


def lane_paths(road_map: RoadMap, graph: LaneGraph, lane: int, start: np.ndarray, length: float) -> list[np.ndarray]:
    """Centreline polylines (N, 2) from ``start`` along ``lane`` and each successor sequence,
    each at least ``length`` m long where the map allows."""
    line = road_map.lanes[lane].centreline
    s = polyline_arclength(line)
    s0 = float(project_to_polyline(start[None], line, s)[0][0])
    head = np.concatenate([interpolate_polyline(line, s, np.array([s0])), line[s > s0]])
    paths: list[np.ndarray] = []

    def extend(path: np.ndarray, k: int, depth: int) -> None:
        have = polyline_arclength(path)[-1]
        if have >= length or not graph.successors[k] or depth > 4:
            paths.append(path)
            return
        for j in graph.successors[k]:
            extend(np.concatenate([path, road_map.lanes[j].centreline[1:]]), j, depth + 1)

    extend(head, lane, 0)
    return paths


def predict_boxes(
    road_map: RoadMap,
    graph: LaneGraph,
    agents: Agents,
    times: np.ndarray,
    margin: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Predicted boxes (K, M, 4, 2) over ``times`` (K,) for M hypotheses, and the agent slot
    (M,) each hypothesis belongs to. Boxes are grown by ``margin`` m in length and width (one
    value, or one per agent slot)."""
    valid = np.flatnonzero(agents.valid)
    lanes = match_lanes(road_map, agents.xy[valid], agents.heading[valid])
    lanes[agents.kind[valid] != AGENT_VEHICLE] = -1  # pedestrians walk where they like: constant velocity
    xy_all, h_all, owner = [], [], []
    for a, lane in zip(valid, lanes):
        dist = agents.speed[a] * times  # (K,)
        if lane < 0 or agents.speed[a] < 0.1:
            d = np.array([np.cos(agents.heading[a]), np.sin(agents.heading[a])])
            xy_all.append(agents.xy[a] + dist[:, None] * d)
            h_all.append(np.full(len(times), agents.heading[a]))
            owner.append(a)
            continue
        for path in lane_paths(road_map, graph, lane, agents.xy[a], float(dist[-1]) + 1.0):
            s = polyline_arclength(path)
            if s[-1] < 1e-6:
                continue
            # Keep the agent's lateral offset from the centreline out of it: boxes ride the lane.
            xy_all.append(interpolate_polyline(path, s, dist))
            h_all.append(polyline_heading(path, s, dist))
            owner.append(a)
    if not owner:
        return np.zeros((len(times), 0, 4, 2)), np.zeros(0, dtype=int)
    xy = np.stack(xy_all, 1)  # (K, M, 2)
    heading = np.stack(h_all, 1)
    owner_arr = np.array(owner)
    grow = np.broadcast_to(np.asarray(margin, float), agents.valid.shape)[owner_arr]
    boxes = box_corners(xy, heading, agents.length[owner_arr] + grow, agents.width[owner_arr] + grow)
    return boxes, owner_arr


CONFLICT_DISTANCE_M = 3.0
CROSSWALK_MARGIN_M = 1.0
CONFLICT_MIN_ANGLE = np.radians(20)


def conflict_zones(road_map: RoadMap, route) -> list[tuple[float, float]]:
    """Route arc-length intervals (s_lo, s_hi) m where lanes off the route cross or oppose it
    within CONFLICT_DISTANCE_M, or the route runs over a crosswalk (within CROSSWALK_MARGIN_M):
    the areas where the ego must yield or commit, and never stop (a car waiting on a crosswalk
    is walked into)."""
    _, _, dirs, owner = road_map.lane_segments
    on_route = np.array([lane.id in route.lane_ids for lane in road_map.lanes])
    heading = polyline_heading(route.centreline, route.s, route.s)
    pi, si = road_map.segment_tree.query(
        shapely.points(route.centreline), predicate="dwithin", distance=CONFLICT_DISTANCE_M
    )
    cos = dirs[si, 0] * np.cos(heading[pi]) + dirs[si, 1] * np.sin(heading[pi])
    hit = ~on_route[owner[si]] & (cos < np.cos(CONFLICT_MIN_ANGLE))
    flag = np.zeros(len(route.s), dtype=bool)
    flag[pi[hit]] = True
    if road_map.crosswalks:
        walks = shapely.union_all(list(road_map.crosswalks)).buffer(CROSSWALK_MARGIN_M)
        flag |= shapely.contains_xy(walks, route.centreline[:, 0], route.centreline[:, 1])
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flag.astype(int), [0]])))
    return [(float(route.s[a]), float(route.s[b - 1])) for a, b in zip(edges[::2], edges[1::2])]
