"""highway-env adapter: the only module that imports highway_env.

We never call ``env.step``: its pandas observation and reward code cost most of a step and
its meta-actions would drive the ego. Instead the env builds the scene at ``reset`` and each
``step`` advances ``road.act(); road.step(dt)`` with the ego's continuous control applied
directly, plus the env's own traffic spawning where it has one.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools

import numpy as np
import shapely
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.road.lane import AbstractLane, LineType, StraightLane
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from map_sim.backends.highway_networks import (
    GeneratedIntersectionEnv,
    GeneratedRoundaboutEnv,
    next_lane_index,
    predict_constant_steering,
)
from map_sim.geometry import polyline_arclength
from map_sim.maps import GENERATORS
from map_sim.observe.can_bus import turn_command
from map_sim.scenarios import ScenarioSpec
from map_sim.types import (
    Agents,
    Control,
    EgoState,
    Lane,
    RoadMap,
    Route,
    ScenarioContext,
    WorldState,
)

AGENT_CAPACITY = 64
ROI_MARGIN_M = 80.0  # map kept around the route: beyond BEV range, so clipping is never seen
SAMPLE_STEP_M = 1.0
CLOSING_M = 0.75  # gaps narrower than 2 × this between lanes are drivable
SUCCESSOR_GAP_M = 1.0  # a lane continues into another only where their ends meet this closely
SUCCESSOR_REACH_M = 8.0  # how far across highway-env moves a car switching lanes at a node (two lanes)
CONNECT_MAX_M = 8.0  # lane ends this close to a successor's start are joined
JUNCTION_HOLE_M2 = 100.0  # gaps between a generated junction's turn lanes are filled up to this
_MARKED = (LineType.STRIPED, LineType.CONTINUOUS, LineType.CONTINUOUS_LINE)


def _quiet(cls: type) -> type:
    """Subclass whose reward code is inert: ``reset`` evaluates it, and roundabout/merge raise
    there under ContinuousAction (an ndarray compared with a list)."""
    return type(
        f"Quiet{cls.__name__}",
        (cls,),
        {"_rewards": lambda self, action: {}, "_reward": lambda self, action: 0.0},
    )


class JunctionIDMVehicle(IDMVehicle):
    """highway-env's IDM traffic for its intersection scenes. IntersectionEnv sets
    DISTANCE_WANTED, COMFORT_ACC_MAX and COMFORT_ACC_MIN on the *class* of its traffic at every
    reset; on IDMVehicle itself that leaked into every later roundabout, merge or highway
    episode in the same process, so an episode's outcome depended on which jobs its worker had
    run before. On this subclass the change stays with the intersection scenes."""


JUNCTION_TRAFFIC = f"{__name__}.{JunctionIDMVehicle.__qualname__}"

ENV_CLASSES = {
    "intersection": _quiet(IntersectionEnv),
    "roundabout": _quiet(RoundaboutEnv),
    "merge": _quiet(MergeEnv),
    "highway": _quiet(HighwayEnv),
    "generated-intersection": _quiet(GeneratedIntersectionEnv),
    "generated-roundabout": _quiet(GeneratedRoundaboutEnv),
}


def highway_config(spec: ScenarioSpec, sim_hz: float, seed: int, destination: str) -> dict:
    """The config dict handed to highway-env for episode ``seed`` (it replaces nested dicts
    rather than merging); a generated family's layout is drawn from the seed's map id."""
    if spec.env not in ENV_CLASSES:
        raise ValueError(f"scenario {spec.id}: unknown highway-env env {spec.env!r}; valid: {', '.join(ENV_CLASSES)}")
    hz = int(round(sim_hz))
    if hz != sim_hz or hz < 1:
        raise ValueError(f"sim_hz must be a positive integer for highway-env, got {sim_hz}")
    config = {
        # Continuous steering/acceleration makes the ego a plain kinematic Vehicle we drive.
        "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True},
        # Evaluated once at reset only (we read road.vehicles ourselves afterwards).
        "observation": {"type": "Kinematics", "vehicles_count": 1},
        "simulation_frequency": hz,
        "policy_frequency": hz,
        "duration": spec.duration_s,
        "offroad_terminal": False,
    }
    if issubclass(ENV_CLASSES[spec.env], IntersectionEnv):
        # Set so highway-env draws nothing for it (our ego has no route of its own there); the
        # generated junction starts the ego in the lane this destination needs.
        config["destination"] = destination
        config["other_vehicles_type"] = JUNCTION_TRAFFIC
    if spec.maps is not None:
        config["layout"] = GENERATORS[spec.maps](spec.map_id(seed))
    config.update(spec.env_config)
    return config


def _sample_lane(lane: AbstractLane, s0: float, s1: float, lateral: float = 0.0) -> np.ndarray:
    """Points (N, 2) along ``lane`` from s0 to s1 at ``lateral`` offset, ~1 m apart."""
    n = max(2, int(np.ceil((s1 - s0) / SAMPLE_STEP_M)) + 1)
    s = np.linspace(s0, s1, n)
    if type(lane) is StraightLane:  # SineLane subclasses StraightLane but bends
        return lane.start + s[:, None] * lane.direction + lateral * lane.direction_lateral
    return np.array([lane.position(si, lateral) for si in s])


def lane_id(index: tuple[str, str, int]) -> str:
    """Our id of highway-env's lane index (start node, end node, lane number): "a->b:k"."""
    return "{}->{}:{}".format(*index)


def _lanes(network) -> list[tuple[str, tuple[str, str, int], AbstractLane]]:
    """(id, highway-env lane index, lane) for every lane of the network."""
    return [
        (lane_id((a, b, k)), (a, b, k), lane)
        for a, tos in network.graph.items()
        for b, lanes in tos.items()
        for k, lane in enumerate(lanes)
    ]


def draw_destination(spec: ScenarioSpec, seed: int) -> str:
    """The route's destination node for episode ``seed`` (one of ``spec.route.destinations``)."""
    rng = np.random.default_rng([int(seed), 0x70A7E])
    return spec.route.destinations[int(rng.integers(len(spec.route.destinations)))]


def build_route(env, spec: ScenarioSpec, destination: str) -> Route:
    """The ego's route along the network to ``destination``.

    On each edge it follows ``spec.route.lane_index`` where set; otherwise the ego's lane on
    the first edge and then the lane starting nearest where the previous one ended (so a
    route keeps to lanes that connect on multi-lane generated roads).
    """
    network, ego = env.road.network, env.vehicle
    start, first, ego_lane_k = ego.lane_index
    nodes = [start] + (network.shortest_path(first, destination) or [first])
    if nodes[-1] != destination:
        raise RuntimeError(f"scenario {spec.id}: no path from {first!r} to {destination!r}")
    edges = list(zip(nodes[:-1], nodes[1:]))
    pieces, ids = [], []
    lane = None
    for n, (a, b) in enumerate(edges):
        lanes = network.graph[a][b]
        if spec.route.lane_index is not None:
            k = min(spec.route.lane_index, len(lanes) - 1)
        elif lane is None:
            k = ego_lane_k
        else:
            k = next_lane_index(lanes, lane)
        lane = lanes[k]
        s0 = lane.local_coordinates(ego.position)[0] if n == 0 else 0.0
        s1 = lane.length
        if n == len(edges) - 1 and spec.route.end_offset_m is not None:
            s1 = min(s1, spec.route.end_offset_m)
        if spec.route.length_m is not None:
            s1 = min(s1, s0 + spec.route.length_m)
        pts = _sample_lane(lane, s0, s1)
        pieces.append(pts if n == 0 else pts[1:])
        ids.append(lane_id((a, b, k)))
    centreline = np.concatenate(pieces)
    s = polyline_arclength(centreline)
    if spec.route.length_m is not None:
        keep = s <= spec.route.length_m + 1e-6
        centreline, s = centreline[keep], s[keep]
    return Route(tuple(ids), centreline, s, turn_command(centreline))


def build_road_map(
    network, roi: shapely.Polygon, env_name: str, fill_holes_m2: float = 0.0, switching: bool = True
) -> RoadMap:
    """Lanes, drivable area, painted dividers and boundary of ``network`` clipped to ``roi``.

    ``switching``: the env's traffic follows highway-env's lane switch at nodes (successors
    include it, ``_with_successors``); False where it keeps to lanes that meet end to start.

    ``fill_holes_m2``: holes in the drivable area smaller than this (m²) are filled. A
    generated junction's turn lanes enclose small gaps that belong to the junction; the
    fixed scenes keep their road map exactly as it was (0).
    """
    lanes: list[Lane] = []
    marked: list[shapely.LineString] = []
    ends: dict[str, list[np.ndarray]] = {}  # node -> end edges (2, 2) of lanes arriving there
    starts: dict[str, list[np.ndarray]] = {}  # node -> start edges of lanes leaving it
    nodes: dict[str, tuple[str, str, int]] = {}  # lane id -> highway-env index (start node, end node, k)
    for id_, index, lane in _lanes(network):
        a, b, _ = index
        centre = _sample_lane(lane, 0.0, lane.length)
        inside = shapely.contains_xy(roi, centre[:, 0], centre[:, 1])
        if inside.sum() < 2:
            continue
        idx = np.flatnonzero(inside)
        s_lo, s_hi = idx[0], idx[-1]  # the ROI is convex, so the kept part is contiguous
        s = np.linspace(0.0, lane.length, len(centre))[s_lo : s_hi + 1]
        width = float(lane.width_at(0.0))
        left = _sample_lane(lane, s[0], s[-1], width / 2)
        right = _sample_lane(lane, s[0], s[-1], -width / 2)
        polygon = shapely.make_valid(shapely.Polygon(np.concatenate([left, right[::-1]])))
        lanes.append(Lane(id_, centre[s_lo : s_hi + 1], width, float(lane.speed_limit), polygon))
        for side, edge in ((0, right), (1, left)):
            if lane.line_types[side] in _MARKED:
                marked.append(shapely.LineString(edge))
        nodes[id_] = index
        ends.setdefault(b, []).append(np.stack([left[-1], right[-1]]))
        starts.setdefault(a, []).append(np.stack([left[0], right[0]]))
    # highway-env's lanes meet only roughly (a roundabout entry ends a few metres from where
    # the ring lane it feeds starts): each arriving lane is joined to each leaving lane at the
    # same node by the hull of their end edges, then small slivers are closed.
    connectors = [
        shapely.MultiPoint(np.concatenate([e, s_])).convex_hull
        for node, arriving in ends.items()
        for e in arriving
        for s_ in starts.get(node, [])
        if np.linalg.norm(e.mean(0) - s_.mean(0)) < CONNECT_MAX_M
    ]
    lanes = _with_successors(lanes, nodes, network if switching else None)
    drivable = shapely.union_all([lane.polygon for lane in lanes] + connectors)
    drivable = drivable.buffer(CLOSING_M).buffer(-CLOSING_M)
    if fill_holes_m2 > 0:
        drivable = _fill_holes(drivable, fill_holes_m2)
    boundary = drivable.boundary
    dividers = shapely.union_all(marked).difference(boundary.buffer(0.3)) if marked else shapely.MultiLineString()
    digest = hashlib.sha1(
        np.round(np.concatenate([lane.centreline for lane in lanes]), 2).tobytes()
    ).hexdigest()[:12]
    return RoadMap(f"{env_name}:{digest}", tuple(lanes), drivable, dividers, boundary, ())


def _fill_holes(area, below_m2: float):
    """``area`` (Polygon or MultiPolygon) without its interior rings smaller than ``below_m2``."""
    def fill(polygon: shapely.Polygon) -> shapely.Polygon:
        keep = [ring for ring in polygon.interiors if shapely.Polygon(ring).area >= below_m2]
        return shapely.Polygon(polygon.exterior, keep)

    return shapely.union_all([fill(p) for p in getattr(area, "geoms", [area])])


def _with_successors(lanes: list[Lane], nodes: dict[str, tuple[str, str, int]], network) -> list[Lane]:
    """Each lane's successors: lanes leaving its end node (``nodes``: id -> highway-env index)
    whose start lies within SUCCESSOR_GAP_M of its (clipped) end, and, given ``network``, the
    lane highway-env's own ``RoadNetwork.next_lane`` moves a car to on each road with another
    number of lanes leaving that node (the closest lane: a car on a roundabout's inner lane
    leaves by the exit lane, across the outer one), where it starts within SUCCESSOR_REACH_M."""
    by_id = {lane.id: lane for lane in lanes}

    def switched_to(lane: Lane) -> list[str]:
        if network is None:
            return []
        index = nodes[lane.id]
        a, b, _ = index
        here = network.get_lane(index)
        ids = [  # same lane counts keep the lane id; those continuations are the first kind
            lane_id(network.next_lane(index, route=[(b, c, None)], position=here.position(here.length, 0.0)))
            for c, road in network.graph.get(b, {}).items()
            if len(road) != len(network.graph[a][b])
        ]
        return [
            i for i in ids
            if i in by_id and np.linalg.norm(by_id[i].centreline[0] - lane.centreline[-1]) < SUCCESSOR_REACH_M
        ]

    return [
        dataclasses.replace(
            lane,
            successors=tuple(
                dict.fromkeys(
                    [
                        o.id
                        for o in lanes
                        if nodes[o.id][0] == nodes[lane.id][1]
                        and np.linalg.norm(o.centreline[0] - lane.centreline[-1]) < SUCCESSOR_GAP_M
                    ]
                    + switched_to(lane)
                )
            ),
        )
        for lane in lanes
    ]


class HighwayBackend:
    """Backend over highway-env's intersection, roundabout, merge and highway scenes, fixed
    or generated (``highway_networks.py``)."""

    pinned = False
    one_per_process = False

    def __init__(self) -> None:
        self._env = None
        self._spec: ScenarioSpec | None = None
        self._slots: dict[int, int] = {}
        self._ids = itertools.count()
        self._dt = 0.1
        self._time = 0.0
        self._step = 0
        self._steps_per_second = 10

    def reset(self, spec: ScenarioSpec, seed: int, sim_hz: float) -> tuple[ScenarioContext, WorldState]:
        destination = draw_destination(spec, seed)
        config = highway_config(spec, sim_hz, seed, destination)
        if self._env is None or self._spec is None or self._spec.env != spec.env:
            self.close()
            self._env = ENV_CLASSES[spec.env](config=config)
        else:
            self._env.configure(config)
        self._spec = spec
        self._env.reset(seed=int(seed))
        self._slots, self._ids = {}, itertools.count()
        self._dt, self._time, self._step = 1.0 / sim_hz, 0.0, 0
        self._steps_per_second = max(1, int(round(sim_hz)))
        ego = self._env.vehicle
        if type(ego) is not Vehicle:
            raise RuntimeError(f"expected a kinematic ego Vehicle, got {type(ego).__name__}")
        ego.action = {"steering": 0.0, "acceleration": 0.0}
        # highway-env flags a crash on a *predicted* overlap and pushes the boxes apart, so they
        # never intersect in the log. A non-solid ego passes through instead; collisions are
        # then decided by our own polygon test on the logged boxes (rollout and metrics).
        ego.solid = False
        # RegulatedRoad predicts every vehicle pair; the ego's default prediction deep-copies the
        # road. Same numbers without the copy (the ego never steers in a prediction).
        ego.predict_trajectory_constant_speed = functools.partial(predict_constant_steering, ego)
        route = build_route(self._env, spec, destination)
        lo, hi = route.centreline.min(0) - ROI_MARGIN_M, route.centreline.max(0) + ROI_MARGIN_M
        road_map = build_road_map(
            self._env.road.network,
            shapely.box(*lo, *hi),
            spec.env,
            JUNCTION_HOLE_M2 if spec.maps else 0.0,
            getattr(ENV_CLASSES[spec.env], "traffic_switches_lanes", True),
        )
        context = ScenarioContext(spec.id, int(seed), road_map, route, self._dt, spec.duration_s)
        return context, self._snapshot()

    def step(self, control: Control) -> WorldState:
        env = self._env
        if env is None:
            raise RuntimeError("step() before reset()")
        env.vehicle.action = {"steering": float(control.steering), "acceleration": float(control.acceleration)}
        env.road.act()
        env.road.step(self._dt)
        # highway-env's IDM traffic is not collision-free at junctions, and its wrecks stop for
        # good, gridlocking the route. They are cleared at once: the ego (non-solid) is never
        # among them, so this never hides an ego collision.
        env.road.vehicles = [v for v in env.road.vehicles if v is env.vehicle or not v.crashed]
        self._step += 1
        if isinstance(env, IntersectionEnv) and self._step % self._steps_per_second == 0:
            # The traffic source and sink of IntersectionEnv.step, without its observation, at
            # its default rate (once per second: highway-env's policy step for this env).
            env._clear_vehicles()
            env._spawn_vehicle(spawn_probability=env.config["spawn_probability"])
        self._time = self._step * self._dt
        return self._snapshot()

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = None

    def _snapshot(self) -> WorldState:
        env = self._env
        ego_v = env.vehicle
        others = [v for v in env.road.vehicles if v is not ego_v]
        if len(others) > AGENT_CAPACITY:
            others.sort(key=lambda v: float(np.hypot(*(v.position - ego_v.position))))
            others = others[:AGENT_CAPACITY]
        live = set()
        agents = Agents.empty(AGENT_CAPACITY)
        if others:
            uid = []
            for v in others:
                if not hasattr(v, "_map_sim_id"):
                    v._map_sim_id = next(self._ids)
                uid.append(v._map_sim_id)
            live = set(uid)
            for gone in [u for u in self._slots if u not in live]:
                del self._slots[gone]
            free = iter(sorted(set(range(AGENT_CAPACITY)) - set(self._slots.values())))
            slots = np.array([self._slots.setdefault(u, next(free)) for u in uid])
            agents.ids[slots] = uid
            agents.xy[slots] = [v.position for v in others]
            agents.heading[slots] = [v.heading for v in others]
            agents.speed[slots] = [v.speed for v in others]
            agents.length[slots] = [v.LENGTH for v in others]
            agents.width[slots] = [v.WIDTH for v in others]
            agents.valid[slots] = True
        else:
            self._slots.clear()
        ego = EgoState(
            float(ego_v.position[0]),
            float(ego_v.position[1]),
            float(ego_v.heading),
            float(ego_v.speed),
            float(ego_v.LENGTH),
            float(ego_v.WIDTH),
        )
        return WorldState(self._time, self._step, ego, agents)
