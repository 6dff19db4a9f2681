"""highway-env road networks and traffic built from generated layouts (``map_sim.maps``).

Part of the highway adapter (with ``highway.py`` the only code importing highway_env). The
node names follow highway-env's fixed scenes — ``o{k}``/``ir{k}``/``il{k}`` at the
intersection, ``{leg}er``/``{leg}es``/``{leg}e``/``{leg}x``/``{leg}xs``/``{leg}xr`` at the
roundabout — so its traffic code, route planning and our route specs work unchanged.

Lane side convention (as highway-env's): a lane's lateral + side is left of its heading;
``line_types[0]`` is drawn at lateral −w/2, ``line_types[1]`` at +w/2. Lane 0 of a road
direction is the one next to the centre line: turns across oncoming traffic leave from it,
kerb-side turns from the kerb lane.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle

from map_sim.maps import LEG_NAMES, IntersectionLayout, RoundaboutLayout, connector, unit

N, C, S = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
SPEED_LIMIT = 10.0  # m/s, as highway-env's intersection
SPAWN_CLEARANCE_M = 15.0  # as highway-env's intersection spawner
# Turn lanes are widened to this, as real junctions widen them for the swept path (a 2 m car
# crabbing round a 12 m curve needs about 3.5 m; see map_sim.maps.KERB_TURN_MIN_RADIUS_M).
TURN_LANE_WIDTH_M = 4.0
# Roundabout entries and exits flare to this width: they curve at 6–15 m radius, where the
# crabbing car sweeps ~1 m more than its width.
FLARE_WIDTH_M = 5.0
RING_LATERAL_ACCEL = 4.0  # m/s²: circulating traffic's speed is sqrt(this × ring radius)


class PolylineLane(AbstractLane):
    """A fixed-width lane along a polyline (N, 2), projected with numpy.

    Stands in for highway-env's ``PolyLaneFixedWidth``, whose spline projection loops in
    Python over its samples and made a generated junction's step ~3× slower (every vehicle
    projects onto every lane every step). Before the first and after the last point the lane
    extends straight, as highway-env's lanes do; heading is interpolated between segment
    midpoints so a vehicle following it turns smoothly.
    """

    def __init__(self, points: np.ndarray, width: float, line_types, priority: int = 0,
                 speed_limit: float = 20.0, forbidden: bool = False) -> None:
        self.points = np.asarray(points, float)
        seg = np.diff(self.points, axis=0)
        self._seg_len = np.linalg.norm(seg, axis=1)
        self._dir = seg / self._seg_len[:, None]
        self._s = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self._heading = np.unwrap(np.arctan2(self._dir[:, 1], self._dir[:, 0]))
        self._mid_s = (self._s[:-1] + self._s[1:]) / 2
        self.length = float(self._s[-1])
        self.width = width
        self.line_types = line_types
        self.priority = priority
        self.speed_limit = speed_limit
        self.forbidden = forbidden

    def position(self, longitudinal: float, lateral: float) -> np.ndarray:
        k = int(np.clip(np.searchsorted(self._s, longitudinal, side="right") - 1, 0, len(self._dir) - 1))
        d = self._dir[k]
        return self.points[k] + d * (longitudinal - self._s[k]) + np.array([-d[1], d[0]]) * lateral

    def heading_at(self, longitudinal: float) -> float:
        return float(np.interp(longitudinal, self._mid_s, self._heading))

    def width_at(self, longitudinal: float) -> float:
        return self.width

    def local_coordinates(self, position: np.ndarray) -> tuple[float, float]:
        rel = np.asarray(position, float) - self.points[:-1]
        along = (rel * self._dir).sum(1)
        t = np.clip(along, 0.0, self._seg_len)
        t[0], t[-1] = min(along[0], self._seg_len[0]), max(along[-1], 0.0)  # the ends extend straight
        if len(t) == 1:
            t[0] = along[0]
        foot = rel - t[:, None] * self._dir
        k = int(np.argmin((foot**2).sum(1)))
        lateral = self._dir[k, 0] * rel[k, 1] - self._dir[k, 1] * rel[k, 0]
        return float(self._s[k] + t[k]), float(lateral)


class IndexedRoadNetwork(RoadNetwork):
    """A RoadNetwork whose ``get_closest_lane_index`` skips lanes that cannot be closest.

    highway-env scores every lane for every vehicle every step (most of a generated junction's
    step). A lane's score (|lateral| + distance past its ends + heading error) is never less
    than the distance from the position to the lane's bounding box, so lanes are scored in
    order of that bound until the bound exceeds the best score; ties go to the earliest lane
    in the network's order, exactly as the exhaustive search breaks them. Circular lanes
    (whose score wraps in angle) are always scored.
    """

    def __init__(self) -> None:
        super().__init__()
        self._index = None

    def add_lane(self, _from: str, _to: str, lane) -> None:
        super().add_lane(_from, _to, lane)
        self._index = None

    def _build_index(self):
        ids, boxes = [], []
        for a, tos in self.graph.items():
            for b, lanes in tos.items():
                for k, lane in enumerate(lanes):
                    ids.append((a, b, k))
                    if isinstance(lane, CircularLane):
                        boxes.append((-np.inf, -np.inf, np.inf, np.inf))
                    else:
                        pts = lane.points if isinstance(lane, PolylineLane) else np.stack([lane.start, lane.end])
                        boxes.append((*pts.min(0), *pts.max(0)))
        self._index = (ids, np.array(boxes))
        return self._index

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None):
        ids, boxes = self._index or self._build_index()
        dx = np.maximum(np.maximum(boxes[:, 0] - position[0], position[0] - boxes[:, 2]), 0.0)
        dy = np.maximum(np.maximum(boxes[:, 1] - position[1], position[1] - boxes[:, 3]), 0.0)
        bound = np.where(np.isinf(boxes[:, 0]), 0.0, np.hypot(dx, dy))
        best, best_k = np.inf, len(ids)
        for k in np.argsort(bound, kind="stable"):
            if bound[k] > best:
                break
            d = self.get_lane(ids[k]).distance_with_heading(position, heading)
            if d < best or (d == best and k < best_k):
                best, best_k = d, k
        return ids[best_k]


def _turn(approach: int, exit_: int) -> str:
    """'kerb' (the short turn, to exit k-1), 'straight' (k+2) or 'across' (the turn across
    oncoming traffic, k+1) from approach k. highway-env draws y downward and calls these
    right and left turns; in map-sim's y-up world frame they are COMMAND_LEFT and
    COMMAND_RIGHT."""
    return {3: "kerb", 2: "straight", 1: "across"}[(exit_ - approach) % 4]


def intersection_network(layout: IntersectionLayout) -> RoadNetwork:
    """The junction of ``layout`` as highway-env lanes (see module docstring for names)."""
    net = IndexedRoadNetwork()
    frames = []
    for c in range(4):
        u, p = layout.axis(c)
        road = layout.road(c)
        frames.append((u, p, layout.stop_distance_m(c), layout.lanes[road], layout.lane_width_m[road], road))
    length = layout.approach_length_m
    for c, (u, p, d, n, w, road) in enumerate(frames):
        priority = 3 if road == 1 else 1
        for k in range(n):
            o = layout.lane_offset_m(c, k)
            inner = (S if n == 1 else C) if k == 0 else S
            net.add_lane(f"o{c}", f"ir{c}", StraightLane(
                u * (d + length) + p * o, u * d + p * o, width=w, line_types=(inner, C if k == n - 1 else N),
                priority=priority, speed_limit=SPEED_LIMIT))
            net.add_lane(f"il{c}", f"o{c}", StraightLane(
                u * d - p * o, u * (d + length) - p * o, width=w,
                line_types=(N if k == 0 else S, C if k == n - 1 else N), priority=priority, speed_limit=SPEED_LIMIT))
    for c, (u, p, d, n, w, road) in enumerate(frames):
        priority = 3 if road == 1 else 1
        for e in ((c - 1) % 4, (c + 1) % 4, (c + 2) % 4):
            ue, pe, de, ne, _, _ = frames[e]
            turn = _turn(c, e)
            pairs = {
                "kerb": [(n - 1, ne - 1)],
                "across": [(0, 0)],
                "straight": [(k, k) for k in range(n)],
            }[turn]
            for k_in, k_out in pairs:
                start = u * d + p * layout.lane_offset_m(c, k_in)
                end = ue * de - pe * layout.lane_offset_m(e, k_out)
                points = connector(start, -u, end, ue)
                net.add_lane(f"ir{c}", f"il{e}", PolylineLane(
                    points, width=w if turn == "straight" else max(w, TURN_LANE_WIDTH_M), line_types=(N, C) if turn == "kerb" else (N, N),
                    priority=priority - (turn == "across"), speed_limit=SPEED_LIMIT))
    return net


def predict_constant_steering(vehicle, times: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    """``Vehicle.predict_trajectory_constant_speed`` for a kinematic vehicle (highway-env's
    default ``constant_steering`` prediction: zero acceleration, its current steering held),
    with the same floating-point steps as ``Vehicle.step`` but no ``deepcopy`` of the vehicle —
    which copies the whole road and every vehicle on it, once per pair of vehicles per
    regulation step (most of a junction step's time).

    Installed on the ego (``HighwayBackend.reset``). Positions (m, world frame) and headings
    (rad) at each of ``times`` (s), identical to highway-env's bit for bit.
    """
    if vehicle.crashed or vehicle.impact is not None or vehicle.prediction_type != "constant_steering" or not (
        vehicle.MIN_SPEED <= vehicle.speed <= vehicle.MAX_SPEED
    ):  # the cases where Vehicle.step would change the speed, the steering or the position
        return type(vehicle).predict_trajectory_constant_speed(vehicle, times)
    beta = np.arctan(1 / 2 * np.tan(float(vehicle.action["steering"])))
    speed, heading, position = vehicle.speed, vehicle.heading, vehicle.position.copy()
    positions, headings = [], []
    for dt in np.diff(np.concatenate(([0.0], times))):
        position += speed * np.array([np.cos(heading + beta), np.sin(heading + beta)]) * dt
        heading += speed * np.sin(beta) / (vehicle.LENGTH / 2) * dt
        positions.append(position.copy())
        headings.append(heading)
    return positions, headings


def plan_route(vehicle, destination: str) -> None:
    """``vehicle.plan_route_to(destination)`` with every lane id pinned to the lane that
    starts where the previous one ends. highway-env leaves them None and, predicting along
    such a route, reuses the current lane id on the next edge (an IndexError when that edge
    has fewer lanes, as our turn connectors do)."""
    vehicle.plan_route_to(destination)
    net = vehicle.road.network
    pinned = [vehicle.route[0]]
    for a, b, k in vehicle.route[1:]:
        pinned.append((a, b, next_lane_index(net.graph[a][b], net.get_lane(pinned[-1])) if k is None else k))
    vehicle.route = pinned


def next_lane_index(lanes: list[AbstractLane], previous: AbstractLane) -> int:
    """Which of an edge's ``lanes`` a car on ``previous`` drives on into: the one starting
    nearest where ``previous`` ends (lanes that connect, on multi-lane generated roads)."""
    end = previous.position(previous.length, 0.0)
    return int(np.argmin([np.linalg.norm(lane.position(0.0, 0.0) - end) for lane in lanes]))


def approach_lane(layout: IntersectionLayout, approach: int, exit_: int, rng: np.random.Generator) -> int:
    """The lane a vehicle from ``approach`` to ``exit_`` drives in: the kerb lane for the
    kerb-side turn, the centre lane to turn across, either going straight."""
    n = layout.lanes[layout.road(approach)]
    turn = _turn(approach, exit_)
    if turn == "kerb":
        return n - 1
    if turn == "across":
        return 0
    return int(rng.integers(n))


class CommittedJunctionRoad(RegulatedRoad):
    """highway-env's right-of-way rule (the lower-priority lane yields; on equal priority the
    car behind), except that a car already inside the junction never yields: it clears the
    junction, and the car still outside yields instead. highway-env stops a yielding car
    wherever it is, so two cars yielding to each other mid-junction — or to an ego waiting at
    its stop line — stood there for good, gridlocking every route through it."""

    def enforce_road_rules(self) -> None:
        """``RegulatedRoad.enforce_road_rules`` with the same decisions in the same order, each
        vehicle's 3 s prediction made once instead of once per pair it is in (highway-env's
        ``is_conflict_possible`` predicts both vehicles of every pair), and the pairs that
        never come within a car length of each other skipped in one vectorised pass: the
        rule was ~20 % of a junction episode's time.

        Exact because nothing a prediction reads changes during the call: a
        ``ControlledVehicle`` predicts along its route from its position and speed, the ego
        (``predict_constant_steering``) from its speed, heading and steering; yielding only
        sets a car's target speed, which no prediction reads. The skip keeps a 1 µm margin over
        highway-env's ``norm > LENGTH`` test, so a pair it would test is always tested (and
        then by highway-env's own rectangle test). Tested against highway-env's rule on
        recorded junction states (``tests/unit/test_junction_traffic.py``).
        """
        for v in self.vehicles:  # unfreeze the cars whose yield has run out: highway-env's code
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= self.YIELD_DURATION * self.REGULATION_FREQUENCY:
                    v.target_speed = v.lane.speed_limit
                    delattr(v, "color")
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        vehicles = self.vehicles
        if len(vehicles) < 2:
            return
        predictions = [v.predict_trajectory_constant_speed(CONFLICT_TIMES_S) for v in vehicles]
        positions = np.array([np.asarray(p, float) for p, _ in predictions])  # (N, T, 2), m
        gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1)  # (N, N, T)
        lengths = np.array([v.LENGTH for v in vehicles], float)
        near = np.triu((gaps <= lengths[:, None, None] + 1e-6).any(-1), 1)
        for i, j in zip(*np.nonzero(near)):  # row-major: the order of highway-env's double loop
            v1, v2 = vehicles[i], vehicles[j]
            if not conflict_possible(v1, v2, predictions[i], predictions[j]):
                continue
            yielding = self.respect_priorities(v1, v2)
            if isinstance(yielding, ControlledVehicle) and not isinstance(yielding, MDPVehicle):
                yielding.color = self.YIELDING_COLOR
                yielding.target_speed = 0
                yielding.is_yielding = True
                yielding.yield_timer = 0

    @staticmethod
    def respect_priorities(v1, v2):
        yielding = RegulatedRoad.respect_priorities(v1, v2)
        if not in_junction(yielding):
            return yielding
        other = v2 if yielding is v1 else v1
        return None if in_junction(other) else other


# highway-env's RegulatedRoad.is_conflict_possible horizon: every 0.25 s up to 3 s.
CONFLICT_TIMES_S = np.arange(0.25, 3, 0.25)


def conflict_possible(v1, v2, prediction_1, prediction_2) -> bool:
    """``RegulatedRoad.is_conflict_possible`` on predictions already made (positions, headings
    at ``CONFLICT_TIMES_S``): whether the two cars' boxes, 1.5 × as long and 0.9 × as wide,
    overlap at any predicted time. highway-env's loop, its tests and thresholds unchanged."""
    for position_1, heading_1, position_2, heading_2 in zip(*prediction_1, *prediction_2, strict=True):
        if np.linalg.norm(position_2 - position_1) > v1.LENGTH:
            continue
        if utils.rotated_rectangles_intersect(
            (position_1, 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, heading_1),
            (position_2, 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, heading_2),
        ):
            return True
    return False


def in_junction(vehicle) -> bool:
    """On one of the junction's connector lanes (highway-env's nodes ``ir*`` -> ``il*``)."""
    return str(vehicle.lane_index[0]).startswith("ir")


class GeneratedIntersectionEnv(IntersectionEnv):
    """highway-env's intersection on the layout in ``config["layout"]``; traffic drives in the
    lane its turn needs and never changes lane (highway-env's MOBIL would swerve across the
    connectors), and the ego starts in the lane its destination (``config["destination"]``)
    needs."""

    traffic_switches_lanes = False  # each car is placed in its turn's lane (approach_lane)

    @property
    def layout(self) -> IntersectionLayout:
        return self.config["layout"]

    def _make_road(self) -> None:
        self.road = CommittedJunctionRoad(
            network=intersection_network(self.layout),
            np_random=self.np_random,
            record_history=self.config["show_trajectories"],
            neighbour_vehicles_connected_lanes=self.config["neighbour_vehicles_connected_lanes"],
        )

    def _make_vehicles(self, n_vehicles: int = 10) -> None:
        # highway-env's population, then the ego moved across to its lane at the same distance.
        super()._make_vehicles(n_vehicles)
        ego = self.controlled_vehicles[0]
        exit_ = int(str(self.config["destination"]).removeprefix("o"))
        index = ("o0", "ir0", approach_lane(self.layout, 0, exit_, self.np_random))
        lane = self.road.network.get_lane(index)
        along = lane.local_coordinates(ego.position)[0]
        ego.position, ego.heading = lane.position(along, 0.0), lane.heading_at(along)
        ego.lane_index, ego.lane = index, lane
        self.road.vehicles = [
            v for v in self.road.vehicles if v is ego or np.linalg.norm(v.position - ego.position) >= 20
        ]

    def _spawn_vehicle(
        self,
        longitudinal: float = 0,
        position_deviation: float = 1.0,
        speed_deviation: float = 1.0,
        spawn_probability: float = 0.6,
        go_straight: bool = False,
    ):
        # IntersectionEnv._spawn_vehicle with the lane chosen for the route (its draws first, in
        # its order, so the traffic stream has the same statistics).
        if self.np_random.uniform() > spawn_probability:
            return None
        route = self.np_random.choice(range(4), size=2, replace=False)
        route[1] = (route[0] + 2) % 4 if go_straight else route[1]
        lane = approach_lane(self.layout, int(route[0]), int(route[1]), self.np_random)
        vehicle_type = utils.class_from_path(self.config["other_vehicles_type"])
        vehicle = vehicle_type.make_on_lane(
            self.road,
            (f"o{route[0]}", f"ir{route[0]}", lane),
            longitudinal=longitudinal + 5.0 + self.np_random.normal() * position_deviation,
            speed=8.0 + self.np_random.normal() * speed_deviation,
        )
        if any(np.linalg.norm(v.position - vehicle.position) < SPAWN_CLEARANCE_M for v in self.road.vehicles):
            return None
        vehicle.enable_lane_change = False
        plan_route(vehicle, f"o{route[1]}")
        vehicle.randomize_behavior()
        self.road.vehicles.append(vehicle)
        return vehicle


def _ring_tangent(deg: float) -> np.ndarray:
    """Direction of travel on the ring (decreasing angle) at angle ``deg``."""
    a = np.radians(deg)
    return np.array([np.sin(a), -np.cos(a)])


def roundabout_network(layout: RoundaboutLayout) -> RoadNetwork:
    """The roundabout of ``layout`` as highway-env lanes (see module docstring for names)."""
    net = IndexedRoadNetwork()
    alpha = layout.node_offset_deg
    nodes = []  # ring nodes in travel order: (name, angle)
    for leg, phi in zip(LEG_NAMES, layout.leg_deg):
        nodes += [(f"{leg}x", phi + alpha), (f"{leg}e", phi - alpha)]
    radii = [layout.radius_m + k * layout.ring_width_m for k in range(layout.ring_lanes)]
    for (a, th_a), (b, th_b) in zip(nodes, nodes[1:] + nodes[:1]):
        while th_b >= th_a:
            th_b -= 360.0
        for k, r in enumerate(radii):
            # The island kerb and the lines between ring lanes are painted; the outer edge is
            # open to the legs (the drivable area's boundary draws it elsewhere).
            inner = C if k == 0 else N
            outer = N if k == len(radii) - 1 else S
            net.add_lane(a, b, CircularLane(
                [0.0, 0.0], r, np.radians(th_a), np.radians(th_b), width=layout.ring_width_m, clockwise=False,
                line_types=(inner, outer)))
    outer_r, w = layout.outer_radius_m, layout.leg_width_m
    d = outer_r + layout.ring_width_m / 2 + layout.entry_gap_m
    far = d + layout.access_length_m
    for leg, phi in zip(LEG_NAMES, layout.leg_deg):
        u = unit(phi)
        p = np.array([u[1], -u[0]])
        net.add_lane(f"{leg}er", f"{leg}es", StraightLane(u * far + p * w / 2, u * d + p * w / 2, width=w, line_types=(S, C)))
        entry = connector(u * d + p * w / 2, -u, outer_r * unit(phi - alpha), _ring_tangent(phi - alpha))
        net.add_lane(f"{leg}es", f"{leg}e", PolylineLane(entry, width=max(w, FLARE_WIDTH_M), line_types=(N, N)))
        exit_ = connector(outer_r * unit(phi + alpha), _ring_tangent(phi + alpha), u * d - p * w / 2, u)
        net.add_lane(f"{leg}x", f"{leg}xs", PolylineLane(exit_, width=max(w, FLARE_WIDTH_M), line_types=(N, N)))
        net.add_lane(f"{leg}xs", f"{leg}xr", StraightLane(u * d - p * w / 2, u * far - p * w / 2, width=w, line_types=(N, C)))
    return net


class GeneratedRoundaboutEnv(RoundaboutEnv):
    """highway-env's roundabout on the layout in ``config["layout"]``: the ego enters from the
    south leg; 3–5 vehicles circulate at sqrt(RING_LATERAL_ACCEL × radius) and 1–2 approach
    from other legs, every one bound for a random exit."""

    @property
    def layout(self) -> RoundaboutLayout:
        return self.config["layout"]

    def _make_road(self) -> None:
        self.road = Road(
            network=roundabout_network(self.layout),
            np_random=self.np_random,
            record_history=self.config["show_trajectories"],
            neighbour_vehicles_connected_lanes=self.config["neighbour_vehicles_connected_lanes"],
        )

    def _make_vehicles(self) -> None:
        rng, net = self.np_random, self.road.network
        ego_lane = net.get_lane(("ser", "ses", 0))
        ego = self.action_type.vehicle_class(
            self.road, ego_lane.position(ego_lane.length - 2.5, 0.0), speed=8.0,
            heading=ego_lane.heading_at(ego_lane.length - 2.5))
        self.road.vehicles.append(ego)
        self.vehicle = ego
        other = utils.class_from_path(self.config["other_vehicles_type"])
        exits = [f"{leg}xr" for leg in LEG_NAMES]
        ring = [(a, b) for a in net.graph for b in net.graph[a] if len(a) == 2 and len(b) == 2]
        placements = []
        for _ in range(int(rng.integers(3, 6))):
            a, b = ring[int(rng.integers(len(ring)))]
            k = int(rng.integers(len(net.graph[a][b])))
            lane = net.graph[a][b][k]
            speed = np.sqrt(RING_LATERAL_ACCEL * lane.radius) + rng.normal()
            placements.append(((a, b, k), rng.uniform(0, lane.length), speed))
        for leg in rng.choice(LEG_NAMES[1:], size=int(rng.integers(1, 3)), replace=False):
            lane = net.get_lane((f"{leg}er", f"{leg}es", 0))
            placements.append(((f"{leg}er", f"{leg}es", 0), lane.length - rng.uniform(10, 50), 8.0 + rng.normal()))
        for index, along, speed in placements:
            vehicle = other.make_on_lane(self.road, index, longitudinal=float(along), speed=float(max(speed, 3.0)))
            if any(np.linalg.norm(v.position - vehicle.position) < SPAWN_CLEARANCE_M for v in self.road.vehicles):
                continue
            vehicle.enable_lane_change = False
            plan_route(vehicle, exits[int(rng.integers(len(exits)))])
            vehicle.randomize_behavior()
            self.road.vehicles.append(vehicle)
