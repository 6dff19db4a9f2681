"""An SPD sequence as the harness's own world states, so every observation path and policy
runs on replays unchanged.

The map becomes a RoadMap, each 10 Hz frame a WorldState (ego = the vehicle LiDAR; agents =
the cooperative labels with speeds from their track's displacement), and the route is the
path the ego drove. Observations built from these are ground-truth perception (labels and
HD map), not sensor data.
"""

from __future__ import annotations

import numpy as np
import shapely

from map_sim.dair.reader import HdMap, SpdReplays, transform_points
from map_sim.geometry import polyline_arclength, wrap_angle
from map_sim.observe.bev import PerceptionConfig
from map_sim.observe.builder import ObservationConfig
from map_sim.types import COMMAND_FORWARD, Agents, EgoState, Lane, RoadMap, Route, ScenarioContext, WorldState

AGENT_CAPACITY = 64
ROUTE_SPACING_M = 0.5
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


def replay_sequence(replays: SpdReplays, sequence: str) -> tuple[ScenarioContext, list[WorldState]]:
    """The context (map, driven route) and one WorldState per 10 Hz frame of ``sequence``."""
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
    path = np.array([(w.ego.x, w.ego.y) for w in worlds])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-3])
    path = path[keep]
    spaced = [path[0]]
    for p in path[1:]:
        if np.linalg.norm(p - spaced[-1]) >= ROUTE_SPACING_M:
            spaced.append(p)
    if len(spaced) < 2:
        spaced.append(spaced[0] + [np.cos(frames[0].yaw), np.sin(frames[0].yaw)])
    line = np.array(spaced)
    route = Route((), line, polyline_arclength(line), COMMAND_FORWARD)
    ctx = ScenarioContext(f"spd:{sequence}", 0, rmap, route, 0.1, float(worlds[-1].time) + 1.0)
    return ctx, worlds
