"""Seeded road-layout generators: a map id always gives the same layout.

A layout is plain data (frozen dataclasses of parameters, metres and degrees); the highway
backend builds a road network from it (``backends/highway_networks.py``). Geometry shared by
the builders — approach frames and the connector curves between lane ends — is here too, so
it can be tested without a simulator. World frame: x right, y as highway-env draws it; angles
are counter-clockwise from +x in that frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from map_sim.geometry import resample_polyline

INTERSECTION_SALT = 0x1A7E  # generator stream of the intersection family
ROUNDABOUT_SALT = 0x20B0
SIGNALISED_SALT = 0x5160
ARTERIAL_SALT = 0xA7E1
CONNECTOR_STEP_M = 0.5
STRAIGHT_TURN_DEG = 30.0  # connectors turning less than this are drawn without a corner point
# highway-env's bicycle model turns about the box centre, so on a curve of radius R a 5 m car's
# front swings 2.5 × (2.5 / R) m inward; on a 3.0 m lane that fits only from about this radius.
KERB_TURN_MIN_RADIUS_M = 12.0


@dataclass(frozen=True)
class IntersectionLayout:
    """A 4-way junction of two roads.

    Road 0 carries approaches 0 and 2, road 1 approaches 1 and 3 (road 1 has priority, as in
    highway-env's fixed intersection). ``lanes``/``lane_width_m`` per road and direction;
    ``approach_deg``: direction of each approach's axis from the junction centre (90° + 90° · k
    plus a skew: approach 0 lies along +y, as highway-env's ``o0``); ``corner_radius_m``: kerb radius at the corners, which with the roads' widths and
    skew sets how far each stop line sits from the centre; ``setback_m``: extra junction size.
    """

    map_id: int
    lanes: tuple[int, int]
    lane_width_m: tuple[float, float]
    approach_deg: tuple[float, float, float, float]
    corner_radius_m: float
    setback_m: float
    approach_length_m: float = 100.0

    def road(self, approach: int) -> int:
        return approach % 2

    def axis(self, approach: int) -> tuple[np.ndarray, np.ndarray]:
        """(u, p): unit vector (2,) from the centre along the approach, and the unit normal
        (2,) toward its incoming lanes (exit lanes lie on -p)."""
        u = unit(self.approach_deg[approach])
        return u, np.array([u[1], -u[0]])

    def lane_offset_m(self, approach: int, lane: int) -> float:
        """Distance (m) of lane ``lane``'s centreline from the approach axis."""
        return (lane + 0.5) * self.lane_width_m[self.road(approach)]

    @cached_property
    def stop_distances_m(self) -> tuple[float, float, float, float]:
        """Distance (m) from the centre to each approach's stop line: both roads' half-widths
        over the sine of the narrowest angle to a neighbour (a skewed neighbour reaches further
        along), plus the kerb radius and setback; then pushed out until every kerb-side turn
        has a centreline radius of at least KERB_TURN_MIN_RADIUS_M."""
        d = []
        for c in range(4):
            own = self.lanes[self.road(c)] * self.lane_width_m[self.road(c)]
            cross = self.lanes[1 - self.road(c)] * self.lane_width_m[1 - self.road(c)]
            gap = min(abs(_wrap_deg(self.approach_deg[c] - self.approach_deg[(c + k) % 4])) for k in (-1, 1))
            d.append((own + cross) / np.sin(np.radians(gap)) + self.corner_radius_m + self.setback_m)
        for _ in range(100):
            tight = [c for c in range(4) if self._kerb_turn_radius(c, d) < KERB_TURN_MIN_RADIUS_M]
            if not tight:
                break
            for c in tight:
                d[c] += 0.25
                d[(c - 1) % 4] += 0.25
        return tuple(float(x) for x in d)  # type: ignore[return-value]

    def stop_distance_m(self, approach: int) -> float:
        return self.stop_distances_m[approach]

    def _kerb_turn_radius(self, c: int, d: list[float]) -> float:
        """Centreline radius (m) of the kerb-side turn from approach c to c-1 at stop distances d."""
        e = (c - 1) % 4
        (u, p), (ue, pe) = self.axis(c), self.axis(e)
        start = u * d[c] + p * self.lane_offset_m(c, self.lanes[self.road(c)] - 1)
        end = ue * d[e] - pe * self.lane_offset_m(e, self.lanes[self.road(e)] - 1)
        return fillet(start, -u, end, ue)[2]


@dataclass(frozen=True)
class RoundaboutLayout:
    """A 4-leg roundabout; traffic circulates with decreasing angle (as highway-env's).

    ``radius_m``: inner ring lane's centreline radius; ``ring_lanes`` of ``ring_width_m``;
    ``leg_deg``: direction of each leg (south, east, north, west order: 90, 0, -90, -180 plus a
    skew); ``leg_width_m``: entry/exit lane width; ``entry_gap_m``: distance from the outer ring
    lane to where each leg's straight road ends.
    """

    map_id: int
    radius_m: float
    ring_lanes: int
    ring_width_m: float
    leg_deg: tuple[float, float, float, float]
    leg_width_m: float
    entry_gap_m: float
    access_length_m: float = 120.0

    @property
    def outer_radius_m(self) -> float:
        return self.radius_m + (self.ring_lanes - 1) * self.ring_width_m

    @property
    def node_offset_deg(self) -> float:
        """Angle between a leg's axis and the ring points its entry and exit join: ~12 m along
        the ring, at most a third of the narrowest angle between neighbouring legs."""
        gaps = [abs(_wrap_deg(a - b)) for a, b in zip(self.leg_deg, self.leg_deg[1:] + self.leg_deg[:1])]
        return float(min(np.degrees(np.arcsin(min(0.7, 12.0 / self.outer_radius_m))), min(gaps) / 3))


LEG_NAMES = ("s", "e", "n", "w")


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def draw_intersection(map_id: int) -> IntersectionLayout:
    """The intersection layout of ``map_id`` (1–2 lanes, 3.0–4.0 m, ±15° skew, 3–9 m kerbs)."""
    rng = np.random.default_rng([INTERSECTION_SALT, int(map_id)])
    lanes = tuple(int(n) for n in rng.integers(1, 3, size=2))
    widths = tuple(float(w) for w in np.round(rng.uniform(3.0, 4.0, size=2), 2))
    skew = rng.uniform(-15.0, 15.0, size=4)
    angles = tuple(float(np.round(_wrap_deg(a), 1)) for a in 90.0 + 90.0 * np.arange(4) + skew)
    return IntersectionLayout(
        int(map_id), lanes, widths, angles,  # type: ignore[arg-type]
        corner_radius_m=float(np.round(rng.uniform(3.0, 9.0), 2)),
        setback_m=float(np.round(rng.uniform(0.0, 3.0), 2)),
    )


def draw_roundabout(map_id: int) -> RoundaboutLayout:
    """The roundabout layout of ``map_id`` (radius 14–28 m, 1–2 ring lanes, ±12° leg skew)."""
    rng = np.random.default_rng([ROUNDABOUT_SALT, int(map_id)])
    skew = rng.uniform(-12.0, 12.0, size=4)
    return RoundaboutLayout(
        int(map_id),
        radius_m=float(np.round(rng.uniform(14.0, 28.0), 2)),
        ring_lanes=int(rng.integers(1, 3)),
        ring_width_m=float(np.round(rng.uniform(3.5, 4.5), 2)),
        leg_deg=tuple(float(a) for a in np.round(np.array([90.0, 0.0, -90.0, -180.0]) + skew, 1)),  # type: ignore[arg-type]
        leg_width_m=float(np.round(rng.uniform(3.2, 4.0), 2)),
        entry_gap_m=float(np.round(rng.uniform(14.0, 24.0), 2)),
    )


@dataclass(frozen=True)
class SignalisedJunctionLayout:
    """A signalised 3- or 4-way junction for SUMO, in SUMO's frame (x east, y north, metres).

    One entry per leg, in counter-clockwise order: ``leg_deg`` direction of the leg from the
    junction centre; ``lanes_in``/``lanes_out`` driving lanes towards / away from the centre
    (the rightmost incoming lane turns right, the leftmost left); ``lane_width_m``;
    ``crosswalk`` whether the leg has a pedestrian crossing (every leg has sidewalks);
    ``corner_radius_m`` the kerb radius netconvert rounds the corners with (it sets the right
    turns' radius and the junction's size). ``cycle_s``/``yellow_s``/``left_green_s``: the
    signal plan netconvert builds.
    """

    map_id: int
    leg_deg: tuple[float, ...]
    lanes_in: tuple[int, ...]
    lanes_out: tuple[int, ...]
    lane_width_m: tuple[float, ...]
    crosswalk: tuple[bool, ...]
    corner_radius_m: float
    cycle_s: int
    yellow_s: int
    left_green_s: int
    speed_limit_m_s: float = 13.89
    leg_length_m: float = 120.0
    sidewalk_width_m: float = 2.0

    @property
    def legs(self) -> int:
        return len(self.leg_deg)


def draw_signalised_junction(map_id: int) -> SignalisedJunctionLayout:
    """The signalised junction of ``map_id``: 3 legs (a T) in a quarter of maps, else 4; legs
    at 90° steps plus a skew of up to ±15°; 1–3 lanes in, 1–2 out, 3.0–3.8 m wide; a crosswalk
    on each leg with probability 0.8; corners of 10–16 m radius (a 5 m car turning about its
    centre needs about 10 m, as ``KERB_TURN_MIN_RADIUS_M`` says for highway-env); a 60–100 s
    cycle."""
    rng = np.random.default_rng([SIGNALISED_SALT, int(map_id)])
    legs = 3 if rng.random() < 0.25 else 4
    base = np.array([-90.0, 0.0, 90.0, 180.0])[:legs]
    skew = rng.uniform(-15.0, 15.0, size=legs)
    return SignalisedJunctionLayout(
        int(map_id),
        leg_deg=tuple(float(a) for a in np.round(base + skew, 1)),
        lanes_in=tuple(int(n) for n in rng.integers(1, 4, size=legs)),
        lanes_out=tuple(int(n) for n in rng.integers(1, 3, size=legs)),
        lane_width_m=tuple(float(w) for w in np.round(rng.uniform(3.0, 3.8, size=legs), 2)),
        crosswalk=tuple(bool(c) for c in rng.random(legs) < 0.8),
        corner_radius_m=float(np.round(rng.uniform(10.0, 16.0), 1)),
        cycle_s=int(rng.integers(60, 101)),
        yellow_s=int(rng.integers(3, 5)),
        left_green_s=int(rng.integers(6, 13)),
    )


@dataclass(frozen=True)
class SignalisedNetworkLayout:
    """Signalised junctions in a row along an east-west road, for SUMO (a single junction is a
    row of one). Junction k is centred at (x_k, 0): x_0 = 0, x_{k+1} - x_k = ``spacing_m[k]``.
    In a row of several, every junction has legs at exactly 0° and 180°, and the east leg of
    junction k is the west leg of junction k + 1: one road, whose lanes and width both
    layouts give alike. ``entry_leg``: the leg of junction 0 the ego drives in on. The signal
    plan (cycle, amber, left-turn green) is junction 0's for all; ``offset``: each junction's
    offset, "" (none), "quarter" or "half" of the cycle (netconvert's tls.quarter-offset /
    tls.half-offset), so that neighbours are not all green at once.
    """

    map_id: int
    junctions: tuple[SignalisedJunctionLayout, ...]
    spacing_m: tuple[float, ...] = ()
    entry_leg: int = 0
    offset: tuple[str, ...] = ("",)

    def __post_init__(self) -> None:
        if len(self.spacing_m) != len(self.junctions) - 1 or len(self.offset) != len(self.junctions):
            raise ValueError(f"map {self.map_id}: {len(self.junctions)} junctions need one spacing fewer and one offset each")

    @property
    def centres_x(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(self.spacing_m)])


def single_junction(layout: SignalisedJunctionLayout) -> SignalisedNetworkLayout:
    """A signalised junction as a network of one, entered on its leg 0."""
    return SignalisedNetworkLayout(layout.map_id, (layout,))


def draw_signalised_arterial(map_id: int) -> SignalisedNetworkLayout:
    """The arterial of ``map_id``: 2 or 3 signalised junctions 90–150 m apart on an east-west
    road, entered from the west. Each junction has side legs north and south (skewed by up to
    ±15°), or, in a third of them, only one (a T); 1–3 lanes each way between junctions, 1–3
    in and 1–2 out on the end legs, 3.0–3.8 m wide; crosswalks with probability 0.8; one
    60–100 s cycle, each junction's offset 0, a quarter or half of it."""
    rng = np.random.default_rng([ARTERIAL_SALT, int(map_id)])
    n = int(rng.integers(2, 4))
    cycle, yellow, left_green = int(rng.integers(60, 101)), int(rng.integers(3, 5)), int(rng.integers(6, 13))
    # the road between junction k and k + 1: lanes eastbound, westbound, width
    links = [(int(rng.integers(1, 4)), int(rng.integers(1, 4)), float(np.round(rng.uniform(3.0, 3.8), 2))) for _ in range(n - 1)]
    junctions = []
    for k in range(n):
        sides = [-90.0, 90.0]
        if rng.random() < 1 / 3:
            sides.pop(int(rng.integers(2)))
        legs = sorted([(deg + float(np.round(rng.uniform(-15.0, 15.0), 1)), "side") for deg in sides] + [(0.0, "east"), (180.0, "west")])
        spec = []  # (deg, lanes in, lanes out, width) per leg, counter-clockwise from south
        for deg, role in legs:
            if role == "east" and k < n - 1:
                east, west, width = links[k]
                spec.append((deg, west, east, width))
            elif role == "west" and k > 0:
                east, west, width = links[k - 1]
                spec.append((deg, east, west, width))
            else:
                spec.append((deg, int(rng.integers(1, 4)), int(rng.integers(1, 3)), float(np.round(rng.uniform(3.0, 3.8), 2))))
        junctions.append(SignalisedJunctionLayout(
            int(map_id),
            leg_deg=tuple(s[0] for s in spec),
            lanes_in=tuple(s[1] for s in spec),
            lanes_out=tuple(s[2] for s in spec),
            lane_width_m=tuple(s[3] for s in spec),
            crosswalk=tuple(bool(c) for c in rng.random(len(spec)) < 0.8),
            corner_radius_m=float(np.round(rng.uniform(10.0, 16.0), 1)),
            cycle_s=cycle,
            yellow_s=yellow,
            left_green_s=left_green,
        ))
    spacing = tuple(float(s) for s in np.round(rng.uniform(90.0, 150.0, size=n - 1), 1))
    offsets = tuple(["", "quarter", "half"][int(i)] for i in rng.integers(0, 3, size=n))
    entry = junctions[0].leg_deg.index(180.0)
    return SignalisedNetworkLayout(int(map_id), tuple(junctions), spacing, entry, ("",) + offsets[1:])


GENERATORS = {
    "intersection": draw_intersection,
    "roundabout": draw_roundabout,
    "signalised-junction": draw_signalised_junction,
    "signalised-arterial": draw_signalised_arterial,
}


def unit(deg: float) -> np.ndarray:
    """Unit vector (2,) at ``deg`` degrees."""
    a = np.radians(deg)
    return np.array([np.cos(a), np.sin(a)])


def fillet(p0: np.ndarray, h0: np.ndarray, p3: np.ndarray, h3: np.ndarray) -> tuple[float, float, float]:
    """(turn, reach, radius) of the widest circular arc tangent to the line through ``p0``
    along unit ``h0`` and the line through ``p3`` along unit ``h3``, between the two points:
    signed turn (rad, counter-clockwise +), distance (m) of its tangent points from where the
    lines meet, and its radius (m). Radius inf where the turn is under STRAIGHT_TURN_DEG or
    the lines do not meet ahead of p0 and behind p3."""
    turn = float(np.arctan2(h0[0] * h3[1] - h0[1] * h3[0], np.dot(h0, h3)))
    if abs(np.degrees(turn)) < STRAIGHT_TURN_DEG:
        return turn, 0.0, np.inf
    a, b = np.linalg.solve(np.stack([h0, h3], axis=1), p3 - p0)  # p0 + a h0 = p3 - b h3
    if a <= 0.5 or b <= 0.5:
        return turn, 0.0, np.inf
    reach = float(min(a, b))
    return turn, reach, reach / np.tan(abs(turn) / 2)


def connector(p0: np.ndarray, h0: np.ndarray, p3: np.ndarray, h3: np.ndarray) -> np.ndarray:
    """Points (N, 2), ~0.5 m apart, of a curve leaving ``p0`` along unit ``h0`` and arriving
    at ``p3`` along unit ``h3``, tangent to both.

    A turn is straight, circular arc (``fillet``), straight: the widest arc that fits, as a
    kerb-following turn is. A near-straight link, or lines that do not meet ahead of p0 and
    behind p3, is a cubic Bézier with handles a third of the chord.
    """
    turn, reach, radius = fillet(p0, h0, p3, h3)
    if np.isfinite(radius):
        corner = p0 + h0 * float(np.linalg.solve(np.stack([h0, h3], axis=1), p3 - p0)[0])
        t0 = corner - h0 * reach
        centre = t0 + np.sign(turn) * radius * np.array([-h0[1], h0[0]])
        phi = np.linspace(0.0, turn, max(3, int(np.ceil(abs(turn) * radius / 0.1))))[:, None]
        r0 = t0 - centre
        arc = centre + np.cos(phi) * r0 + np.sin(phi) * np.array([-r0[1], r0[0]])
        return _resample(np.concatenate([p0[None], arc, p3[None]]))
    chord = float(np.linalg.norm(p3 - p0))
    t = np.linspace(0.0, 1.0, max(3, int(np.ceil(chord * 1.6 / CONNECTOR_STEP_M))))[:, None]
    c1, c2 = p0 + h0 * chord / 3, p3 - h3 * chord / 3
    dense = (1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * c1 + 3 * (1 - t) * t**2 * c2 + t**3 * p3
    return _resample(dense)


def _resample(points: np.ndarray) -> np.ndarray:
    """``points`` (N, 2) resampled at ~CONNECTOR_STEP_M by arc length (Bézier parameters
    crowd where the curve bends)."""
    return resample_polyline(points, CONNECTOR_STEP_M, min_points=3)