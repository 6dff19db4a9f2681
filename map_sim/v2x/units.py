"""Roadside units: where a scenario's units stand, found from its road map.

A unit is mounted high at a corner of a junction, looking over it. Junctions are where lane
centrelines of different directions cross; each cluster of crossings is one junction, and its
unit stands on the nearest off-road point along one of eight directions from the cluster's
centre, facing the centre. The road map alone decides it, so every backend (highway-env,
SUMO, replays) places units the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from map_sim.types import RoadMap, ScenarioContext

CROSSING_MIN_ANGLE_RAD = math.radians(30)  # lanes meeting at a shallower angle merge, not cross
JUNCTION_RADIUS_M = 30.0  # crossings closer than this to a cluster belong to its junction
KERB_MARGIN_M = 1.0  # how far off the drivable area the unit stands


@dataclass(frozen=True)
class RoadsideSpec:
    """What a scenario declares: a unit at each junction of its map, mounted ``height_m``
    high, sensing out to ``range_m``."""

    height_m: float = 6.0
    range_m: float = 60.0


@dataclass(frozen=True)
class RoadsideUnit:
    """One unit: world pose (x, y m; heading rad, facing its junction), mount height (m),
    sensing range (m), and the junction centre it looks over."""

    id: str
    x: float
    y: float
    heading: float
    height_m: float
    range_m: float
    junction: tuple[float, float]

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])


def junction_centres(road_map: RoadMap) -> np.ndarray:
    """(J, 2) world m: the mean crossing point of each junction, ordered by x then y."""
    lanes = [lane.centreline for lane in road_map.lanes if len(lane.centreline) >= 2]
    points = []
    lines = np.array([shapely.LineString(c) for c in lanes])
    tree = shapely.STRtree(lines)
    for i, j in zip(*tree.query(lines, predicate="crosses")):
        if i >= j:
            continue
        hit = shapely.intersection(lines[i], lines[j])
        for p in getattr(hit, "geoms", [hit]):
            if p.geom_type != "Point":
                continue
            xy = np.array(p.coords[0])
            if _crossing_angle(lanes[i], lanes[j], xy) >= CROSSING_MIN_ANGLE_RAD:
                points.append(xy)
    clusters: list[list[np.ndarray]] = []
    for p in points:  # single linkage: a crossing joins the first cluster it is near
        for c in clusters:
            if min(np.linalg.norm(p - q) for q in c) <= JUNCTION_RADIUS_M:
                c.append(p)
                break
        else:
            clusters.append([p])
    centres = np.array([np.mean(c, axis=0) for c in clusters]).reshape(-1, 2)
    return centres[np.lexsort((centres[:, 1], centres[:, 0]))]


def _crossing_angle(a: np.ndarray, b: np.ndarray, at: np.ndarray) -> float:
    """Angle (rad, in [0, π/2]) between polylines a and b (N, 2) near the point ``at``."""
    def direction(line: np.ndarray) -> np.ndarray:
        k = int(np.argmin(np.linalg.norm(line[:-1] - at, axis=1) + np.linalg.norm(line[1:] - at, axis=1)))
        d = line[k + 1] - line[k]
        return d / np.linalg.norm(d)

    cos = abs(float(direction(a) @ direction(b)))
    return math.acos(min(1.0, cos))


def place_units(road_map: RoadMap, spec: RoadsideSpec) -> tuple[RoadsideUnit, ...]:
    """One unit per junction of ``road_map``: at the nearest point 1 m off the drivable area
    along the eight compass directions from the junction centre, facing it."""
    units = []
    drivable = road_map.drivable.buffer(KERB_MARGIN_M)
    shapely.prepare(drivable)
    for k, centre in enumerate(junction_centres(road_map)):
        best = None
        for angle in np.arange(8) * math.pi / 4 + math.pi / 8:  # off the axes: the corners
            u = np.array([math.cos(angle), math.sin(angle)])
            for d in np.arange(2.0, 60.0, 0.5):
                p = centre + d * u
                if not drivable.contains(shapely.Point(p)):
                    if best is None or d < best[0]:
                        best = (d, p, angle)
                    break
        if best is None:
            continue  # a junction with no kerb within 60 m: nowhere to mount a unit
        _, p, angle = best
        heading = math.atan2(-math.sin(angle), -math.cos(angle))
        units.append(RoadsideUnit(f"rsu{k}", float(p[0]), float(p[1]), heading, spec.height_m, spec.range_m,
                                  (float(centre[0]), float(centre[1]))))
    return tuple(units)


_PLACED: dict[tuple[str, RoadsideSpec], tuple[RoadsideUnit, ...]] = {}


def units_at(road_map: RoadMap, poses: list[tuple[str, float, float, float]], spec: RoadsideSpec) -> tuple[RoadsideUnit, ...]:
    """Units standing where a log says they stood (id, x, y m, heading rad: a replayed
    sequence's infrastructure side), with ``spec``'s height and range (a log has neither),
    each looking over the map's junction centre nearest it (its own position on a map without one)."""
    centres = junction_centres(road_map) if poses else np.zeros((0, 2))
    out = []
    for uid, x, y, heading in poses:
        near = centres[np.argmin(np.linalg.norm(centres - [x, y], axis=1))] if len(centres) else (x, y)
        out.append(RoadsideUnit(uid, float(x), float(y), float(heading), spec.height_m, spec.range_m,
                                (float(near[0]), float(near[1]))))
    return tuple(out)


def roadside_units(context: ScenarioContext) -> tuple[RoadsideUnit, ...]:
    """The episode's units: a replayed log's own (``context.roadside``), else those its
    scenario declares (``ScenarioSpec.roadside``), placed on its map (cached per map);
    ValueError naming the scenario where it declares none."""
    from map_sim.scenarios import get_scenario

    if context.roadside is not None:
        return context.roadside
    spec = get_scenario(context.scenario_id).roadside
    if spec is None:
        raise ValueError(f"scenario {context.scenario_id} declares no roadside units: V2X needs one that does")
    key = (context.road_map.map_id, spec)
    if key not in _PLACED:
        _PLACED[key] = place_units(context.road_map, spec)
    return _PLACED[key]
