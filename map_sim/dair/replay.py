"""An SPD sequence as the harness's own world states, so every observation path and policy
runs on replays unchanged.

The map becomes a RoadMap, each 10 Hz frame a WorldState (ego = the vehicle LiDAR; agents =
the cooperative labels with speeds from their track's displacement), and the route is the
centreline of the map's lanes the ego drove through (the path it drove where they do not
follow it). Observations built from these are ground-truth perception (labels and
HD map), not sensor data.
"""

from __future__ import annotations

import numpy as np
import shapely

from map_sim.dair.reader import HdMap, SpdReplays, transform_points
from map_sim.geometry import interpolate_polyline, polyline_arclength, polyline_heading, project_to_polyline, wrap_angle
from map_sim.observe.bev import PerceptionConfig
from map_sim.observe.builder import ObservationConfig
from map_sim.types import COMMAND_FORWARD, Agents, EgoState, Lane, RoadMap, Route, ScenarioContext, WorldState
from map_sim.v2x.units import RoadsideSpec, units_at

AGENT_CAPACITY = 64
ROUTE_SPACING_M = 0.5
LANE_ROUTE_MAX_M = 2.0  # a lane chain further than this from the driven path is not its route
# Ground-truth perception: labels and map are drawn as they are, at the harness's grid.
REPLAY_OBSERVATION = ObservationConfig(
    perception=PerceptionConfig(range_m=1e3, occlusion=False, dropout=0.0, jitter_m=0.0, jitter_rad=0.0)
)


def road_map(hd: HdMap) -> RoadMap:
    lanes = []
    for k, lane_id in enumerate(hd.lane_ids):
        left, right = hd.boundaries[2 * k], hd.boundaries[2 * k + 1]
        n = min(len(left), len(right))
        width = float(np.median(np.linalg.norm(left[:n] - right[:n], axis=1))) if n else 3.5
        polygon = shapely.make_valid(shapely.Polygon(hd.lane_polygons[k]))
        lanes.append(Lane(lane_id, hd.centrelines[k], width, hd.speed_limits[k], polygon, hd.successors[k]))
    areas = [lane.polygon for lane in lanes] + [shapely.make_valid(shapely.Polygon(p)) for p in hd.junctions + hd.crosswalks]
    drivable = shapely.union_all(areas)
    boundary = drivable.boundary
    lines = shapely.union_all([shapely.LineString(b) for b in hd.boundaries if len(b) >= 2])
    crosswalks = tuple(shapely.make_valid(shapely.Polygon(p)) for p in hd.crosswalks)
    return RoadMap(f"spd:{hd.name}", tuple(lanes), drivable, lines.difference(boundary.buffer(0.3)), boundary, crosswalks)


LANE_MATCH_MAX_ANGLE = np.radians(45)  # a lane more than this off the path's direction is not driven


def lanes_along(road_map: RoadMap, line: np.ndarray) -> tuple[str, ...]:
    """The ids of the lanes a path (N, 2) world m drives through, in order, walking the map's
    topology: a point stays on the current lane while it is inside it, and moves on to the
    successor it is in, or to any lane it is in where no successor holds it; where several
    hold it (junction lanes overlap), to the one that holds the path longest. A route carries them for what reads lane
    attributes off it (a planner's speed limit, which lanes are its own)."""
    if not road_map.lanes or len(line) < 2:
        return ()
    s = polyline_arclength(line)
    heading = polyline_heading(line, s, s)
    cost = np.full((len(road_map.lanes), len(line)), np.inf)  # heading difference where inside
    for k, lane in enumerate(road_map.lanes):
        inside = shapely.contains_xy(lane.polygon, line[:, 0], line[:, 1])
        if inside.any() and len(lane.centreline) >= 2:
            lane_s = polyline_arclength(lane.centreline)
            at, _ = project_to_polyline(line[inside], lane.centreline, lane_s)
            cost[k, inside] = np.abs(wrap_angle(polyline_heading(lane.centreline, lane_s, at) - heading[inside]))
    cost[cost > LANE_MATCH_MAX_ANGLE] = np.inf
    held = np.isfinite(cost)
    # run[k, i]: how many points from i on lane k holds without a break
    run = np.zeros(cost.shape, dtype=int)
    for i in range(len(line) - 1, -1, -1):
        run[:, i] = np.where(held[:, i], 1 + (run[:, i + 1] if i + 1 < len(line) else 0), 0)
    index = {lane.id: k for k, lane in enumerate(road_map.lanes)}
    path: list[int] = []
    for i in range(len(line)):
        if path and held[path[-1], i]:
            continue
        successors = [index[n] for n in road_map.lanes[path[-1]].successors if n in index] if path else []
        for pool in (successors, range(len(road_map.lanes))):
            pool = [k for k in pool if held[k, i]]
            if pool:  # the lane that holds the path longest, then the one nearest its direction
                path.append(min(pool, key=lambda k: (-run[k, i], cost[k, i])))
                break
    return tuple(road_map.lanes[k].id for k in path)


def driven_path(xy: np.ndarray, heading: float) -> np.ndarray:
    """A logged ego's positions (T, 2) world m as a polyline with vertices ROUTE_SPACING_M
    apart (standing still adds none); one metre along ``heading`` where it never moved."""
    xy = xy[np.concatenate([[True], np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-3])]
    spaced = [xy[0]]
    for p in xy[1:]:
        if np.linalg.norm(p - spaced[-1]) >= ROUTE_SPACING_M:
            spaced.append(p)
    if len(spaced) < 2:
        spaced.append(spaced[0] + [np.cos(heading), np.sin(heading)])
    return np.array(spaced)


def lane_route(road_map: RoadMap, lane_ids: tuple[str, ...], path: np.ndarray) -> np.ndarray | None:
    """The centreline (M, 2) of the chain of lanes ``lane_ids`` from beside the driven
    ``path``'s start to beside its end, vertices ROUTE_SPACING_M apart; None where there is no
    chain or it strays more than LANE_ROUTE_MAX_M from the path.

    The route a planner follows is the lanes', as in the scene the log came from: the driven
    path is the log's tracker having cut each bend already, and followed as a route it is cut
    again (the expert left the road on left turns that way)."""
    lanes = {lane.id: lane for lane in road_map.lanes}
    if not lane_ids or any(i not in lanes for i in lane_ids):
        return None
    parts = [lanes[i].centreline for i in lane_ids]
    chain = np.concatenate([parts[0]] + [p[1:] if np.allclose(p[0], q[-1]) else p for q, p in zip(parts, parts[1:])])
    chain = chain[np.concatenate([[True], np.linalg.norm(np.diff(chain, axis=0), axis=1) > 1e-6])]
    if len(chain) < 2:
        return None
    s = polyline_arclength(chain)
    first, last = parts[0], parts[-1]  # project the ends onto their own lanes (a ring passes itself)
    start = project_to_polyline(path[:1], first, polyline_arclength(first))[0][0]
    end_on_last = project_to_polyline(path[-1:], last, polyline_arclength(last))[0][0]
    end = s[-1] - (polyline_arclength(last)[-1] - end_on_last)
    if end - start < 2 * ROUTE_SPACING_M:
        return None
    line = interpolate_polyline(chain, s, np.append(np.arange(start, end, ROUTE_SPACING_M), end))
    _, lateral = project_to_polyline(path, line, polyline_arclength(line))
    return line if np.abs(lateral).max() <= LANE_ROUTE_MAX_M else None


def replay_sequence(
    replays: SpdReplays, sequence: str, roadside: RoadsideSpec | None = None
) -> tuple[ScenarioContext, list[WorldState]]:
    """The context (map, driven route) and one WorldState per 10 Hz frame of ``sequence``;
    given ``roadside`` (the replay scenario's), the context carries the roadside units of the
    sequence's infrastructure side, at their recorded poses with that spec's height and range."""
    frames = replays.frames[sequence]
    hd = replays.maps.get(frames[0].map_name)
    rmap = road_map(hd) if hd else RoadMap(f"spd:none:{sequence}", (), shapely.Polygon(), shapely.MultiLineString(), shapely.MultiLineString())
    worlds, slots, last = [], {}, {}
    t0 = frames[0].timestamp
    for f in frames:
        ego_xy = f.world_lidar[:2, 3]
        agents = Agents.empty(AGENT_CAPACITY)
        for b in f.boxes[:AGENT_CAPACITY]:
            slot = slots.setdefault(b.track_id, len(slots) % AGENT_CAPACITY)
            xy = transform_points(f.world_lidar, np.array([b.x, b.y]))
            heading = float(wrap_angle(b.yaw + f.yaw))
            prev = last.get(b.track_id)
            speed = float(np.linalg.norm(xy - prev[0]) / (f.timestamp - prev[1])) if prev else 0.0
            last[b.track_id] = (xy, f.timestamp)
            agents.ids[slot] = int(b.track_id) if b.track_id.isdigit() else slot
            agents.xy[slot], agents.heading[slot], agents.speed[slot] = xy, heading, speed
            agents.length[slot], agents.width[slot], agents.valid[slot] = b.length, b.width, True
        speed = 0.0
        if worlds:
            p = worlds[-1]
            speed = float(np.hypot(ego_xy[0] - p.ego.x, ego_xy[1] - p.ego.y) / max(f.timestamp - t0 - p.time, 1e-6))
        worlds.append(WorldState(f.timestamp - t0, len(worlds), EgoState(float(ego_xy[0]), float(ego_xy[1]), f.yaw, speed), agents))
    if len(worlds) > 1:  # the first frame has no past: its speed is the forward difference
        w0, w1 = worlds[0], worlds[1]
        v0 = float(np.hypot(w1.ego.x - w0.ego.x, w1.ego.y - w0.ego.y) / max(w1.time - w0.time, 1e-6))
        worlds[0] = WorldState(w0.time, w0.step, EgoState(w0.ego.x, w0.ego.y, w0.ego.heading, v0), w0.agents)
    line = driven_path(np.array([(w.ego.x, w.ego.y) for w in worlds]), frames[0].yaw)
    lane_ids = lanes_along(rmap, line)
    centreline = lane_route(rmap, lane_ids, line)
    if centreline is None:  # no lanes, or they do not follow the log: the driven path itself
        centreline = line
    route = Route(lane_ids, centreline, polyline_arclength(centreline), COMMAND_FORWARD)
    units = None
    if roadside is not None:
        poses = [(u.sequence, *u.world_lidar[:2, 3], u.yaw) for u in replays.units.get(sequence, ())]
        units = units_at(rmap, poses, roadside)
    ctx = ScenarioContext(f"spd:{sequence}", 0, rmap, route, 0.1, float(worlds[-1].time) + 1.0, roadside=units)
    return ctx, worlds
