"""Frozen dataclasses that flow through the harness.

Frames: ``world`` is the simulator's planar frame (x, y in metres, heading in radians measured
from +x towards +y); ``ego`` is centred on the ego's box centre with x forward and y left, as
the DAIR-V2X vehicle LiDAR frame. Every stage takes one of these and returns a new one; none of
them holds a reference back to a simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping

import numpy as np
import shapely

from map_sim.geometry import box_corners, to_local

COMMAND_RIGHT, COMMAND_LEFT, COMMAND_FORWARD = 0, 1, 2
AGENT_VEHICLE, AGENT_PEDESTRIAN = 0, 1  # Agents.kind
COMMAND_NAMES = {COMMAND_RIGHT: "right", COMMAND_LEFT: "left", COMMAND_FORWARD: "forward"}


@dataclass(frozen=True)
class EgoState:
    """Ego pose and speed in the world frame (m, rad, m/s); box size in m."""

    x: float
    y: float
    heading: float
    speed: float
    length: float = 5.0
    width: float = 2.0

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])

    def corners(self) -> np.ndarray:
        """(4, 2) box corners in the world frame, as ``geometry.box_corners`` orders and computes
        them (the same float operations, bit for bit), in Python floats: it runs every step,
        where numpy's per-call cost on a single box is most of the work."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        hl, hw = self.length / 2, self.width / 2
        x, y = self.x, self.y
        return np.array(
            [
                (c * hl - s * hw + x, s * hl + c * hw + y),
                (c * -hl - s * hw + x, s * -hl + c * hw + y),
                (c * -hl - s * -hw + x, s * -hl + c * -hw + y),
                (c * hl - s * -hw + x, s * hl + c * -hw + y),
            ]
        )


@dataclass(frozen=True)
class Agents:
    """Other road users as fixed-capacity arrays; slot ``k`` holds the same agent while it lives.

    ids (A,) int64 (-1 in empty slots), xy (A, 2) m world, heading (A,) rad, speed (A,) m/s
    along the heading, length/width (A,) m, valid (A,) bool, kind (A,) int8 (AGENT_VEHICLE or
    AGENT_PEDESTRIAN).
    """

    ids: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    valid: np.ndarray
    kind: np.ndarray

    @classmethod
    def empty(cls, capacity: int) -> Agents:
        return cls(
            ids=np.full(capacity, -1, dtype=np.int64),
            xy=np.zeros((capacity, 2)),
            heading=np.zeros(capacity),
            speed=np.zeros(capacity),
            length=np.zeros(capacity),
            width=np.zeros(capacity),
            valid=np.zeros(capacity, dtype=bool),
            kind=np.zeros(capacity, dtype=np.int8),
        )

    @property
    def capacity(self) -> int:
        return int(self.valid.shape[0])

    @property
    def velocity(self) -> np.ndarray:
        """(A, 2) m/s world."""
        return self.speed[:, None] * np.stack([np.cos(self.heading), np.sin(self.heading)], -1)

    def corners(self) -> np.ndarray:
        """(A, 4, 2) box corners in the world frame (garbage in invalid slots), read-only.

        Computed on first call and kept: a backend fills the arrays before it hands the
        snapshot on, and the BEV draws each snapshot at several planner calls (as the current
        frame, then as history)."""
        kept = self.__dict__.get("_corners")
        if kept is None:
            kept = box_corners(self.xy, self.heading, self.length, self.width)
            kept.flags.writeable = False
            object.__setattr__(self, "_corners", kept)
        return kept


@dataclass(frozen=True)
class Lane:
    """One lane: centreline (N, 2) world m, sampled along its direction of travel, and the
    ids of its successor lanes (the map's topology, as the backend or map file gives it)."""

    id: str
    centreline: np.ndarray
    width: float
    speed_limit: float
    polygon: shapely.Polygon
    successors: tuple[str, ...] = ()  # ids of the lanes this one leads into


@dataclass(frozen=True)
class RoadMap:
    """Static map of one episode, in the world frame.

    ``drivable`` is the union of lane polygons; ``dividers`` are painted lane lines inside it;
    ``boundary`` is the outline of ``drivable``; ``crosswalks`` is empty where the backend has
    none. ``map_id`` identifies identical geometry so rasters can be cached across episodes.
    """

    map_id: str
    lanes: tuple[Lane, ...]
    drivable: shapely.Geometry
    dividers: shapely.Geometry
    boundary: shapely.Geometry
    crosswalks: tuple[shapely.Polygon, ...] = ()

    @cached_property
    def lane_segments(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Centreline segments: starts (S, 2), ends (S, 2), unit directions (S, 2), lane (S,)."""
        starts, ends, owner = [], [], []
        for k, lane in enumerate(self.lanes):
            a, b = lane.centreline[:-1], lane.centreline[1:]
            keep = np.linalg.norm(b - a, axis=1) > 1e-9
            starts.append(a[keep])
            ends.append(b[keep])
            owner.append(np.full(int(keep.sum()), k))
        a, b = np.concatenate(starts), np.concatenate(ends)
        d = b - a
        return a, b, d / np.linalg.norm(d, axis=1, keepdims=True), np.concatenate(owner)

    @cached_property
    def segment_tree(self) -> shapely.STRtree:
        """Spatial index over ``lane_segments`` (same order)."""
        a, b, _, _ = self.lane_segments
        return shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))


@dataclass(frozen=True)
class Route:
    """The ego's route: centreline (N, 2) world m with arc length ``s`` (N,) from its start.

    ``command`` is the route's overall turn (COMMAND_*); the per-step driving command is
    derived from the route ahead of the ego (see ``observe.can_bus.route_command``).
    """

    lane_ids: tuple[str, ...]
    centreline: np.ndarray
    s: np.ndarray
    command: int

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @cached_property
    def line(self) -> shapely.LineString:
        """The centreline as a shapely line, built once per route (progress is measured on it
        every step)."""
        return shapely.LineString(self.centreline)


@dataclass(frozen=True)
class WorldState:
    """A snapshot of the simulation at ``time`` (s) after ``step`` simulator steps.

    ``signals``: (junction lane id, state) for every signal-controlled lane through a
    junction, the state in SUMO's letters (``r`` red, ``y`` amber, ``g``/``G`` green, ``o``
    off); empty on backends without signals. ``ego_entered_red``: the ego's front crossed its
    stop line on red during the step that led here. ``simulator_contacts``: the simulator's own
    collision report, for comparison with our geometric check (which alone decides
    collisions): (agent id, the simulator's collision type) for each agent whose contact with
    the ego began in this step (-1 for an agent never in view); None where the simulator
    reports none (highway-env).
    """

    time: float
    step: int
    ego: EgoState
    agents: Agents
    ego_entered_red: bool = False
    signals: tuple[tuple[str, str], ...] = ()
    simulator_contacts: tuple[tuple[int, str], ...] | None = None


@dataclass(frozen=True, eq=False)
class LoggedEgo:
    """The ego as a replayed log drove it: the log's ``sequence`` id, times (T,) s from the
    episode start (increasing), xy (T, 2) m world, heading (T,) rad, speed (T,) m/s."""

    sequence: str
    times: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray

    def xy_at(self, t: np.ndarray | float) -> np.ndarray:
        """(..., 2) logged positions at times ``t`` (s), held at the log's ends."""
        t = np.asarray(t, float)
        return np.stack([np.interp(t, self.times, self.xy[:, 0]), np.interp(t, self.times, self.xy[:, 1])], -1)


@dataclass(frozen=True)
class ScenarioContext:
    """What stays fixed over one episode: ids, map, route, rates and limits; for a replayed
    log (``spd-replay``) also how the logged ego drove (``logged_ego``) and the roadside units
    its infrastructure side recorded (``roadside``, ``v2x.units.RoadsideUnit``; empty where it
    has none; None: the scenario's own placement applies)."""

    scenario_id: str
    seed: int
    road_map: RoadMap
    route: Route
    sim_dt: float
    time_limit_s: float
    logged_ego: LoggedEgo | None = None
    roadside: tuple[Any, ...] | None = None


@dataclass(frozen=True)
class CanBus:
    """Ego CAN-bus status from pose differences.

    speed m/s, accel_lon / accel_lat m/s² in the ego frame, yaw_rate rad/s, heading rad (world, wrapped to [-pi, pi)),
    command (COMMAND_*), dt the interval used for the differences (s).
    """

    speed: float
    accel_lon: float
    accel_lat: float
    yaw_rate: float
    heading: float
    command: int
    dt: float

    def vector(self) -> np.ndarray:
        """(5,) float32: speed, accel_lon, accel_lat, yaw_rate, heading."""
        return np.array(
            [self.speed, self.accel_lon, self.accel_lat, self.yaw_rate, self.heading], np.float32
        )


@dataclass(frozen=True)
class Privileged:
    """Ground truth a non-privileged policy never sees: the world, exact map, route, map masks."""

    world: WorldState
    context: ScenarioContext
    map_masks: np.ndarray  # (4, H, W) uint8 {0, 1}: drivable, divider, crosswalk, boundary


@dataclass(frozen=True)
class Observation:
    """What a policy sees at one planner call.

    bev (C, H, W) uint8 ego-frame raster (row 0 = farthest ahead, column 0 = farthest left);
    ``channels`` names the C layers. ``privileged`` is None unless the policy asked for it.
    ``v2x``: the latest message arrived from each roadside unit, in the ego frame
    (``map_sim.v2x.fusion.ReceivedMessage``); empty without cooperation.
    """

    time: float
    bev: np.ndarray
    channels: tuple[str, ...]
    can_bus: CanBus
    privileged: Privileged | None = None
    v2x: tuple = ()

    @property
    def command(self) -> int:
        return self.can_bus.command


PLAN_STEPS = 10
PLAN_DT = 0.5
PLAN_TIMES = np.arange(1, PLAN_STEPS + 1) * PLAN_DT  # (10,) s: the waypoints' times
PLAN_TIMES.setflags(write=False)


@dataclass(frozen=True)
class Plan:
    """Planned trajectory: waypoints (10, 2) m in the ego frame at t = 0.5, 1.0, ..., 5.0 s.

    ``info`` carries policy-specific per-call outputs (e.g. MAP's fusion weight) for recorders.
    """

    waypoints: np.ndarray
    dt: float = PLAN_DT
    info: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Control:
    """Ego actuation: acceleration m/s², front-wheel steering angle rad (positive = left)."""

    acceleration: float
    steering: float


@dataclass(frozen=True)
class PlanCall:
    """One planner call: the plan used, its wall time, whether the policy's plan was rejected
    (and why), and the simulation time (s) and ego pose it was issued at (the plan's frame)."""

    plan: Plan
    latency_ms: float
    invalid: bool
    reason: str = ""
    time: float = 0.0
    ego: EgoState | None = None


@dataclass(frozen=True)
class Frame:
    """One simulator step: the state reached and the control that was applied before it."""

    world: WorldState
    control: Control | None
    plan_call: PlanCall | None = None


@dataclass(frozen=True)
class EpisodeLog:
    """Everything metrics need, logged at the simulator rate. frames[0] is the reset state."""

    context: ScenarioContext
    policy: str
    frames: tuple[Frame, ...]
    termination: str
    plan_budget_ms: float = 100.0
    error: str = ""  # the simulator's message when termination is "backend_error"
    v2x: object | None = None  # map_sim.v2x.link.V2XTraffic of a cooperative episode

    @property
    def dt(self) -> float:
        return self.context.sim_dt

    @cached_property
    def times(self) -> np.ndarray:
        """(T,) s."""
        return np.array([f.world.time for f in self.frames])

    @cached_property
    def ego(self) -> np.ndarray:
        """(T, 6): x, y, heading, speed, length, width."""
        return np.array(
            [
                (e.x, e.y, e.heading, e.speed, e.length, e.width)
                for e in (f.world.ego for f in self.frames)
            ]
        )

    @cached_property
    def future_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """(T, 10) the log step 0.5 … 5 s after each step, clipped to the last step, and
        (T, 10) whether that step exists."""
        stride = int(round(PLAN_DT / self.dt))
        idx = np.arange(len(self.frames))[:, None] + stride * np.arange(1, PLAN_STEPS + 1)
        return np.minimum(idx, len(self.frames) - 1), idx < len(self.frames)

    @cached_property
    def ego_future(self) -> np.ndarray:
        """(T, 10, 2) the ego's logged positions 0.5 … 5 s after each step, in that step's ego
        frame; past the episode's end the last position repeats (see ``future_steps``)."""
        idx, _ = self.future_steps
        return to_local(self.ego[idx, :2], self.ego[:, None, :2], self.ego[:, 2:3])  # one origin per row

    @cached_property
    def ego_corners(self) -> np.ndarray:
        """(T, 4, 2) world."""
        e = self.ego
        return box_corners(e[:, :2], e[:, 2], e[:, 4], e[:, 5])

    @cached_property
    def agents(self) -> Agents:
        """Agents stacked over time: every field gains a leading (T,) axis."""
        a = [f.world.agents for f in self.frames]
        return Agents(
            **{name: np.stack([getattr(x, name) for x in a]) for name in Agents.__dataclass_fields__}
        )

    @property
    def plan_calls(self) -> list[PlanCall]:
        return [f.plan_call for f in self.frames if f.plan_call is not None]
