"""SUMO adapter through libsumo: the only module that imports libsumo.

Each episode builds (or reuses) the network of its map id (``sumo_networks.py``), starts SUMO
in this process, lets seeded traffic warm up, and inserts the ego on its route. From then on
the ego is ours: every step its kinematic bicycle state (``kinematics.bicycle_step``, the
equations of highway-env's ``Vehicle.step``, so the tracker behaves alike on every backend)
is integrated from the tracker's control and placed into SUMO with ``moveToXY``, where SUMO's own vehicles see it
and react to it through their car-following. SUMO never decides a collision for us: it is
told to only warn (``--collision.action warn``), and never to teleport. Its collision list
(which repeats a pair every step while the boxes overlap) is reduced to onsets and logged
beside ours (``WorldState.simulator_contacts``). An error raised by libsumo during a step
becomes ``BackendError``: the episode ends as ``backend_error``.

Frames: SUMO's x east, y north is our world frame as it is. SUMO reports a vehicle's front
bumper (``getPosition``) and its angle in degrees clockwise from north; our states hold the box
centre and the heading counter-clockwise from +x: ``heading = radians(90 - angle)``.

libsumo runs one simulation per process (a second ``start`` silently replaces the first), so
one backend at a time may hold it; the executors run SUMO episodes in worker processes.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import shapely

from map_sim.backends import BackendError
from map_sim.backends.slots import AgentSlots
from map_sim.backends.sumo_networks import as_network, build_network, leg_edges, leg_nodes
from map_sim.events import route_progress_m
from map_sim.kinematics import bicycle_step
from map_sim.geometry import polyline_arclength, project_to_polyline, resample_polyline
from map_sim.maps import GENERATORS, SignalisedJunctionLayout, SignalisedNetworkLayout
from map_sim.scenarios import ScenarioSpec
from map_sim.types import (
    AGENT_PEDESTRIAN,
    AGENT_VEHICLE,
    COMMAND_FORWARD,
    COMMAND_LEFT,
    COMMAND_RIGHT,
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
SAMPLE_STEP_M = 1.0  # lane centrelines are resampled this finely (SUMO's shapes are sparse)
EGO_ID = "ego"
EGO_LENGTH_M, EGO_WIDTH_M = 5.0, 2.0
EGO_START_M = 70.0  # the ego starts this far before its stop line
EGO_SPEED_M_S = 8.0
EGO_CLEARANCE_M = 15.0  # traffic this close to the ego's start is removed when it appears
ROUTE_END_M = 40.0  # the route ends this far into the exit leg
WARM_UP_S = 20.0  # traffic runs this long before the ego is inserted
DEMAND_VEH_S = (0.06, 0.16)  # per approach, drawn per episode
DEMAND_PED_S = (0.02, 0.06)  # per crosswalk, drawn per episode
PED_START_M = (5.0, 30.0)  # pedestrians appear this far from the junction along a sidewalk
PEDESTRIAN_BOX_M = 0.5  # a pedestrian's box (m, square): SUMO's 0.215 × 0.478 m is a torso
TURNS = {"r": COMMAND_RIGHT, "s": COMMAND_FORWARD, "l": COMMAND_LEFT}
# libsumo's variable ids (the values of libsumo.VAR_*, fixed by the TraCI protocol), read by subscription
POSITION, ANGLE, SPEED = 0x42, 0x43, 0x40
AGENT_VARS = (POSITION, ANGLE, SPEED)  # a vehicle's length and width are read once, when it departs
VEHICLES, PERSONS = 0xA4, 0xAE  # libsumo.CMD_GET_VEHICLE_VARIABLE, CMD_GET_PERSON_VARIABLE: context domains
# The world state holds the agents within this range of the ego's front bumper (SUMO's
# context subscription, so neither SUMO nor we pay for the rest of the network): the BEV sees
# 50 m, and the expert's 5 s check horizon reaches agents up to ~5 s × (14 + 10) m/s away.
SENSING_RANGE_M = 120.0

_holder: SumoBackend | None = None  # the backend whose simulation libsumo runs now


@lru_cache(maxsize=1)
def _libsumo():
    """libsumo, imported with stdout sent to stderr: its import prints a pyarrow-version
    warning there otherwise, and stdout carries machine-readable output."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        with contextlib.redirect_stdout(sys.stderr):
            import libsumo
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
    return libsumo


@dataclass(frozen=True)
class Passage:
    """A route the ego can drive without changing lanes: in on the network's entry leg, through
    every junction (straight through all but the last), out on an end leg of the last. ``lanes``: the approach lane,
    then every junction lane and road lane in order, then the exit lane; ``stops``: per
    junction passed, (traffic light id, link index, its first junction lane), whose start is
    the stop line; ``direction``: SUMO's letter (r / s / l) for the turn at the last junction."""

    exit: tuple[int, int]  # (junction, leg) the passage leaves the network on
    lanes: tuple[str, ...]
    stops: tuple[tuple[str, int, str], ...]
    direction: str


@dataclass(frozen=True)
class SumoNetwork:
    """A built network as the backend uses it: the road map, the passages from the entry leg,
    and the edges (in, out) of every leg."""

    path: Path
    road_map: RoadMap
    passages: tuple[Passage, ...]
    legs: dict[tuple[int, int], tuple[str, str]]
    ends: tuple[tuple[int, int], ...]  # the legs that end the network, in order


@lru_cache(maxsize=16)
def load_network(layout: SignalisedJunctionLayout | SignalisedNetworkLayout) -> SumoNetwork:
    """The network of ``layout``, built on first use, read with sumolib into our road map."""
    import sumolib

    layout = as_network(layout)
    path = build_network(layout)
    net = sumolib.net.readNet(str(path), withInternal=True, withPedestrianConnections=True)
    lanes, crosswalks, dividers, kerbs = [], [], [], []
    for edge in net.getEdges(withInternal=True):
        if edge.getFunction() == "crossing":
            crosswalks += [_lane_polygon(lane) for lane in edge.getLanes()]
            continue
        if edge.getFunction() == "walkingarea":
            if edge.getID().startswith(":C"):  # a junction's sidewalk corners (the ends' are empty)
                kerbs += [shapely.make_valid(shapely.Polygon(lane.getShape())) for lane in edge.getLanes()]
            continue
        driving = [lane for lane in edge.getLanes() if lane.allows("passenger")]
        for lane in driving:
            # a lane leads into the junction lane its connection runs through, else straight
            # into the next road lane (sumolib names a junction lane's onward lane as a via too)
            successors = [c.getViaLaneID() or c.getToLane().getID() for c in lane.getOutgoing()]
            centre = resample_polyline(np.array(lane.getShape(), float), SAMPLE_STEP_M)
            lanes.append(Lane(lane.getID(), centre, float(lane.getWidth()), float(lane.getSpeed()), _lane_polygon(lane), tuple(successors)))
        if edge.getFunction() != "internal":
            # painted lines between neighbouring driving lanes of one edge
            for a, b in zip(driving[:-1], driving[1:]):
                dividers.append(shapely.LineString(_offset(np.array(a.getShape(), float), a.getWidth() / 2)))
    junctions = [shapely.Polygon(net.getNode(f"C{k}").getShape()) for k in range(len(layout.junctions))]
    # SUMO's junction shape takes in the corners where pedestrians wait: they are not road
    kerbs = shapely.union_all(kerbs)
    drivable = shapely.union_all([lane.polygon for lane in lanes] + [j.difference(kerbs) for j in junctions])
    boundary = drivable.boundary
    divider_lines = shapely.union_all(dividers).difference(boundary.buffer(0.3)) if dividers else shapely.MultiLineString()
    road_map = RoadMap(f"sumo:{path.parent.name}", tuple(lanes), drivable, divider_lines, boundary, tuple(crosswalks))
    legs = leg_edges(layout)
    ends = tuple(key for key, other in leg_nodes(layout).items() if other.startswith("L"))
    return SumoNetwork(path, road_map, _passages(net, layout, legs, ends), legs, ends)


def _passages(net, layout: SignalisedNetworkLayout, legs, ends) -> tuple[Passage, ...]:
    """Every passage from the entry leg, the first found per exit leg, searching lanes
    right to left and connections in SUMO's order."""
    exits = {legs[key][1]: key for key in ends}
    found: dict[tuple[int, int], Passage] = {}

    def walk(lane, route: tuple[str, ...], stops: tuple, turns: tuple[str, ...]) -> None:
        edge = lane.getEdge().getID()
        if edge in exits:
            if len(turns) == len(layout.junctions) and all(t == "s" for t in turns[:-1]):
                found.setdefault(exits[edge], Passage(exits[edge], route, stops, turns[-1]))
            return
        for conn in lane.getOutgoing():
            to = conn.getToLane()
            if to.allows("passenger"):
                vias = _via_lanes(net, conn)
                walk(to, route + vias + (to.getID(),), stops + ((conn.getTLSID(), conn.getTLLinkIndex(), vias[0]),), turns + (conn.getDirection(),))

    for lane in net.getEdge(legs[(0, layout.entry_leg)][0]).getLanes():
        if lane.allows("passenger"):
            walk(lane, (lane.getID(),), (), ())
    return tuple(found[key] for key in sorted(found))


def _via_lanes(net, conn) -> tuple[str, ...]:
    """The internal lanes a connection drives through (a turn may wait half-way, on a second
    internal lane: sumolib gives it as the via of the first one's connection)."""
    vias = [conn.getViaLaneID()]
    while True:
        onward = [c.getViaLaneID() for c in net.getLane(vias[-1]).getOutgoing() if c.getViaLaneID()]
        if not onward:
            return tuple(vias)
        vias.append(onward[0])


def _lane_polygon(lane) -> shapely.Polygon:
    return shapely.LineString(lane.getShape()).buffer(lane.getWidth() / 2, cap_style="flat")


def _offset(line: np.ndarray, d: float) -> np.ndarray:
    """``line`` (N, 2) shifted ``d`` m to its left (SUMO lanes are numbered right to left)."""
    tangent = np.gradient(line, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return line + d * np.stack([-tangent[:, 1], tangent[:, 0]], -1)


def draw_passage(layout: SignalisedNetworkLayout, network: SumoNetwork, spec: ScenarioSpec, seed: int) -> Passage:
    """The ego's passage in episode ``seed``: drawn among those whose last turn is one of
    ``spec.route.destinations`` (``r``/``s``/``l``), in the order of their exit legs."""
    rng = np.random.default_rng([int(seed), 0x5E90])
    options = [p for p in network.passages if p.direction in spec.route.destinations]
    if not options:
        raise RuntimeError(f"scenario {spec.id}: map {layout.map_id} has no passage turning {spec.route.destinations}")
    return options[int(rng.integers(len(options)))]


def _route(network: SumoNetwork, passage: Passage) -> Route:
    """The ego's route: the approach lane from EGO_START_M before its stop line, every lane of
    the passage, and the exit lane up to ROUTE_END_M."""
    lanes = {lane.id: lane for lane in network.road_map.lanes}
    a = lanes[passage.lanes[0]].centreline
    sa = polyline_arclength(a)
    keep = sa >= sa[-1] - EGO_START_M
    start = np.interp(sa[-1] - EGO_START_M, sa, a[:, 0]), np.interp(sa[-1] - EGO_START_M, sa, a[:, 1])
    pieces = [np.vstack([start, a[keep]])] + [lanes[v].centreline for v in passage.lanes[1:-1]]
    e = lanes[passage.lanes[-1]].centreline
    se = polyline_arclength(e)
    end = np.array([np.interp(ROUTE_END_M, se, e[:, 0]), np.interp(ROUTE_END_M, se, e[:, 1])])
    pieces.append(np.vstack([e[1:][se[1:] < ROUTE_END_M], end]))
    centreline = np.concatenate(pieces)
    step = np.linalg.norm(np.diff(centreline, axis=0), axis=1) > 1e-6
    centreline = centreline[np.concatenate([[True], step])]
    return Route(passage.lanes, centreline, polyline_arclength(centreline), TURNS[passage.direction])


def sumo_command(network: Path, dt: float, seed: int) -> list[str]:
    """SUMO's command line for one episode: collisions are only reported (we decide them, and
    SUMO must never remove the ego), checked on junctions too, and only for real overlaps
    (``mingap-factor 0``: by default a car closer than its minGap already counts); nothing is
    ever teleported."""
    return [
        "sumo", "-n", str(network), "--step-length", f"{dt}", "--seed", str(int(seed) % (2**31)),
        "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
        "--collision.action", "warn", "--collision.check-junctions", "true", "--collision.mingap-factor", "0",
        "--time-to-teleport", "-1",
    ]


class SumoBackend:
    """Backend over generated signalised junctions in SUMO (see module docstring)."""

    pinned = False
    one_per_process = True  # libsumo: one simulation per process

    def __init__(self, demand_veh_s: tuple[float, float] = DEMAND_VEH_S) -> None:
        """``demand_veh_s``: the range each approach's vehicle rate (1/s) is drawn from per
        episode (a benchmark raises it to fill the roads)."""
        self.demand_veh_s = demand_veh_s
        self._running = False
        self._slots = AgentSlots(AGENT_CAPACITY)
        self._ego = EgoState(0.0, 0.0, 0.0, 0.0, EGO_LENGTH_M, EGO_WIDTH_M)
        self._steering = 0.0
        self._dt, self._time, self._step = 0.1, 0.0, 0
        self._stops: list[tuple[float, str, int]] = []  # (stop line's route arc length, light, link)
        self._front = 0.0
        self._route: Route | None = None
        self._signal_lanes: dict[str, tuple[str, ...]] = {}  # light -> junction lane per link
        self._driving: set[str] = set()
        self._entered_red = False
        self._in_contact: set[str] = set()  # SUMO ids SUMO reported touching the ego last step
        self._sizes: dict[str, tuple[float, float]] = {}  # vehicle id -> (length, width) m

    def reset(self, spec: ScenarioSpec, seed: int, sim_hz: float) -> tuple[ScenarioContext, WorldState]:
        global _holder
        if _holder is not None and _holder is not self:
            raise RuntimeError(
                "libsumo runs one simulation per process and another SumoBackend holds it: "
                "close() that one first, or run SUMO episodes in worker processes (--executor process)"
            )
        if spec.maps is None:
            raise ValueError(f"scenario {spec.id}: the SUMO backend needs a generated map family")
        self.close()
        ts = _libsumo()
        layout = as_network(GENERATORS[spec.maps](spec.map_id(seed)))
        network = load_network(layout)
        passage = draw_passage(layout, network, spec, seed)
        self._dt = 1.0 / sim_hz
        ts.start(sumo_command(network.path, self._dt, seed))
        _holder, self._running = self, True
        self._sizes = {}
        self.spawn_demand(ts, network, layout, spec, seed)
        for _ in range(int(round(WARM_UP_S / self._dt))):
            ts.simulationStep()
        route = _route(network, passage)
        self._driving = {lane.id for lane in network.road_map.lanes}
        self._insert_ego(ts, route, passage)
        self._read_sizes(ts, ts.vehicle.getIDList())
        for domain in (VEHICLES, PERSONS):  # one result dict holds both, keyed by id
            ts.vehicle.subscribeContext(EGO_ID, domain, SENSING_RANGE_M, AGENT_VARS)
        self._route = route
        starts = {lane.id: lane.centreline[0] for lane in network.road_map.lanes}
        at = project_to_polyline(np.array([starts[lane] for _, _, lane in passage.stops]), route.centreline, route.s)[0]
        self._stops = [(float(s), light, link) for s, (light, link, _) in zip(at, passage.stops)]
        self._front = self._front_s()  # the front's arc length, kept from step to step
        self._signal_lanes = {
            light: tuple(links[0][2] if links else "" for links in ts.trafficlight.getControlledLinks(light))
            for light in ts.trafficlight.getIDList()
        }
        self._entered_red = False
        self._in_contact = set()
        self._slots = AgentSlots(AGENT_CAPACITY)
        self._time, self._step = 0.0, 0
        context = ScenarioContext(spec.id, int(seed), network.road_map, route, self._dt, spec.duration_s)
        return context, self._snapshot(ts, ())

    def spawn_demand(self, ts, network: SumoNetwork, layout: SignalisedNetworkLayout, spec: ScenarioSpec, seed: int) -> None:
        """Add the episode's seeded vehicles and pedestrians to the running simulation ``ts``
        (public for ``benchmarks/bench_sumo.py``, whose bare reference runs the same demand)."""
        self._spawn_traffic(ts, network, spec, seed)
        self._spawn_pedestrians(ts, network, layout, spec, seed)

    def _spawn_traffic(self, ts, network: SumoNetwork, spec: ScenarioSpec, seed: int) -> None:
        """Seeded demand: per end leg a Poisson stream over warm-up and episode, each car to a
        uniformly drawn other end leg, by SUMO's fastest route."""
        rng = np.random.default_rng([int(seed), 0x7AFF])
        horizon = WARM_UP_S + spec.duration_s
        routes: set[str] = set()
        for a in network.ends:
            rate = rng.uniform(*self.demand_veh_s)
            t = rng.exponential(1 / rate)
            n = 0
            targets = [b for b in network.ends if b != a]
            while t < horizon:
                b = targets[int(rng.choice(len(targets)))]
                route_id = f"r{a[0]}.{a[1]}_{b[0]}.{b[1]}"
                if route_id not in routes:
                    ts.route.add(route_id, list(ts.simulation.findRoute(network.legs[a][0], network.legs[b][1]).edges))
                    routes.add(route_id)
                ts.vehicle.add(f"v{a[0]}.{a[1]}.{n}", route_id, depart=f"{t:.1f}", departLane="best", departSpeed="max")
                t += rng.exponential(1 / rate)
                n += 1

    def _spawn_pedestrians(self, ts, network: SumoNetwork, layout: SignalisedNetworkLayout, spec: ScenarioSpec, seed: int) -> None:
        """Seeded pedestrians: per leg with a crosswalk a Poisson stream, each appearing on
        the sidewalk of one side of the leg and walking across to the other (SUMO routes them
        over the crossing and they wait for its signal)."""
        rng = np.random.default_rng([int(seed), 0x9ED5])
        horizon = WARM_UP_S + spec.duration_s
        for k, junction in enumerate(layout.junctions):
            for i in range(junction.legs):
                if not junction.crosswalk[i]:
                    continue
                into, away = network.legs[(k, i)]
                rate = rng.uniform(*DEMAND_PED_S)
                t, n = rng.exponential(1 / rate), 0
                while t < horizon:
                    near = rng.uniform(*PED_START_M)
                    sides = (into, away) if rng.random() < 0.5 else (away, into)
                    # along-edge position: the edge into the junction runs towards it, the other away
                    at = {into: ts.lane.getLength(f"{into}_0") - near, away: near}
                    pid = f"p{k}.{i}.{n}"
                    ts.person.add(pid, sides[0], pos=at[sides[0]], depart=round(t, 1))
                    ts.person.appendWalkingStage(pid, list(sides), arrivalPos=at[sides[1]])
                    t += rng.exponential(1 / rate)
                    n += 1

    def _insert_ego(self, ts, route: Route, passage: Passage) -> None:
        approach = passage.lanes[0]
        ts.route.add("r_ego", [lane.rsplit("_", 1)[0] for lane in passage.lanes if not lane.startswith(":")])
        ts.vehicletype.copy("DEFAULT_VEHTYPE", "ego_type")
        ts.vehicletype.setLength("ego_type", EGO_LENGTH_M)
        ts.vehicletype.setWidth("ego_type", EGO_WIDTH_M)
        ts.vehicle.add(EGO_ID, "r_ego", typeID="ego_type", depart="now", departLane=approach.rsplit("_", 1)[1], departSpeed=f"{EGO_SPEED_M_S}")
        ts.vehicle.setSpeedMode(EGO_ID, 0)
        ts.vehicle.setLaneChangeMode(EGO_ID, 0)
        # Traffic standing where the ego appears would be a collision at t = 0 that nobody
        # caused: cars on the approach within EGO_CLEARANCE_M of the start are taken out.
        for v in ts.vehicle.getIDList():
            if v != EGO_ID and np.hypot(*(np.array(ts.vehicle.getPosition(v)) - route.centreline[0])) < EGO_CLEARANCE_M:
                ts.vehicle.remove(v)
        d = route.centreline[1] - route.centreline[0]
        self._ego = EgoState(float(route.centreline[0, 0]), float(route.centreline[0, 1]), float(np.arctan2(d[1], d[0])), EGO_SPEED_M_S, EGO_LENGTH_M, EGO_WIDTH_M)
        self._steering = 0.0
        self._place_ego(ts)
        ts.simulationStep()

    def _place_ego(self, ts) -> None:
        e = self._ego
        ahead = e.length / 2  # SUMO places a vehicle by its front bumper
        x, y = e.x + ahead * math.cos(e.heading), e.y + ahead * math.sin(e.heading)
        ts.vehicle.moveToXY(EGO_ID, "", -1, x, y, angle=90.0 - math.degrees(e.heading), keepRoute=2)
        ts.vehicle.setSpeed(EGO_ID, max(e.speed, 0.0))

    def step(self, control: Control) -> WorldState:
        if not self._running:
            raise RuntimeError("step() before reset()")
        ts = _libsumo()
        try:
            return self._step_sumo(ts, control)
        except (ts.TraCIException, ts.FatalTraCIError) as error:
            raise BackendError(f"SUMO failed in step {self._step + 1}: {type(error).__name__}: {error}") from error

    def _step_sumo(self, ts, control: Control) -> WorldState:
        dt = self._dt
        self._ego = bicycle_step(self._ego, control, dt)
        self._place_ego(ts)
        ts.simulationStep()
        self._read_sizes(ts, ts.simulation.getDepartedIDList())
        self._step += 1
        self._time = self._step * dt
        before, self._front = self._front, self._front_s()
        self._entered_red = any(
            before <= s < self._front and ts.trafficlight.getRedYellowGreenState(light)[link] in "rR"
            for s, light, link in self._stops
        )
        return self._snapshot(ts, self._contact_onsets(ts))

    def _contact_onsets(self, ts) -> tuple[tuple[str, str], ...]:
        """(SUMO id, collision type) of each agent SUMO reports touching the ego now and did
        not the step before."""
        now = {}
        for c in ts.simulation.getCollisions():
            if EGO_ID in (c.collider, c.victim):
                now[c.victim if c.collider == EGO_ID else c.collider] = c.type
        onsets = tuple((key, kind) for key, kind in sorted(now.items()) if key not in self._in_contact)
        self._in_contact = set(now)
        return onsets

    def _front_s(self) -> float:
        """Arc length (m) of the ego's front bumper along its route."""
        e = self._ego
        return float(route_progress_m(self._route, e.xy)[0]) + e.length / 2

    def _read_sizes(self, ts, vehicles) -> None:
        """Note the length and width of each vehicle in ``vehicles`` (just departed): a
        vehicle's size never changes, so it is read once, and the id's presence here is what
        tells a vehicle from a person in the context results."""
        for v in vehicles:
            if v != EGO_ID:
                self._sizes[v] = (ts.vehicle.getLength(v), ts.vehicle.getWidth(v))

    def _snapshot(self, ts, onsets: tuple[tuple[str, str], ...]) -> WorldState:
        found = ts.vehicle.getContextSubscriptionResults(EGO_ID)  # {id: {var: value}} in range, in id order
        # One row per agent, vehicles first: x, y (a vehicle's front bumper, a person's
        # centre), SUMO's angle, speed, length, width. A vehicle is what has a size noted.
        sizes, vehicles, persons, vehicle_rows, person_rows = self._sizes, [], [], [], []
        for key, v in found.items():
            size = sizes.get(key)
            if size is not None:
                vehicles.append(key)
                vehicle_rows.append((*v[POSITION], v[ANGLE], v[SPEED], *size))
            elif key != EGO_ID:
                persons.append(key)
                person_rows.append((*v[POSITION], v[ANGLE], v[SPEED], PEDESTRIAN_BOX_M, PEDESTRIAN_BOX_M))
        keys = vehicles + persons
        n_vehicles = len(vehicles)
        rows = np.array(vehicle_rows + person_rows, float).reshape(-1, 6)
        length, width = rows[:, 4], rows[:, 5]
        heading = np.radians(90.0 - rows[:, 2])
        speed = rows[:, 3]
        kind = np.repeat(np.array([AGENT_VEHICLE, AGENT_PEDESTRIAN]), [n_vehicles, len(persons)])
        centre = rows[:, :2].copy()
        ahead = length[:n_vehicles] / 2
        centre[:n_vehicles, 0] -= ahead * np.cos(heading[:n_vehicles])
        centre[:n_vehicles, 1] -= ahead * np.sin(heading[:n_vehicles])
        keep, kept = slice(None), keys
        if len(keys) > AGENT_CAPACITY:  # the nearest, in SUMO's order among equals
            keep = np.sort(np.argsort(np.hypot(*(centre - self._ego.xy).T), kind="stable")[:AGENT_CAPACITY])
            kept = [keys[k] for k in keep]
        agents = Agents.empty(AGENT_CAPACITY)
        uid, slots = self._slots.place(kept)
        if len(uid):
            agents.ids[slots] = uid
            agents.xy[slots] = centre[keep]
            agents.heading[slots] = heading[keep]
            agents.speed[slots] = speed[keep]
            agents.length[slots] = length[keep]
            agents.width[slots] = width[keep]
            agents.kind[slots] = kind[keep]
            agents.valid[slots] = True
        signals = tuple(
            (lane, state)
            for light, lanes in self._signal_lanes.items()
            for lane, state in zip(lanes, ts.trafficlight.getRedYellowGreenState(light))
            if lane in self._driving  # driving lanes only, not the crossings
        )
        contacts = tuple((self._slots.id_of(key), kind) for key, kind in onsets)
        return WorldState(self._time, self._step, self._ego, agents, self._entered_red, signals, contacts)

    def close(self) -> None:
        global _holder
        if self._running:
            ts = _libsumo()
            self._running = False
            try:
                ts.close()
            except (ts.TraCIException, ts.FatalTraCIError):
                pass  # a simulation that failed may fail to close too; it is gone either way
        if _holder is self:
            _holder = None
