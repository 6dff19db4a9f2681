"""The event rules on a hand-built straight road (lane edge at |y| = 2 m, ego box 5 × 2 m)."""

import numpy as np
import pytest

from map_sim import events
from map_sim.events import Termination
from map_sim.geometry import box_corners, boxes_overlap, polyline_arclength, project_to_polyline
from map_sim.types import EgoState, Route, WorldState
from tests.builders import agents_at, straight_road, straight_route


def world(x=0.0, y=0.0, heading=0.0, time=1.0, agents=()):
    return WorldState(time, 10, EgoState(x, y, heading, 5.0), agents_at(4, list(agents)))


@pytest.mark.parametrize("y, offroad", [(1.29, False), (1.31, True), (-1.31, True), (0.0, False)])
def test_offroad_is_a_corner_beyond_0_3_m(y, offroad):
    # The outer corners sit at |y| + 1: 0.29 m past the edge is still on the road, 0.31 m is not.
    assert events.ego_offroad(world(y=y), straight_road()) is offroad


def test_corner_distances_are_exact_outside_and_zero_inside():
    corners = np.array([[[0.0, 0.0], [10.0, 2.5], [10.0, -3.0], [10.0, 1.0]]])
    d = events.corner_offroad_m(straight_road(), corners)
    assert d.shape == (1, 4) and d[0] == pytest.approx([0.0, 0.5, 1.0, 0.0])


def test_collision_is_box_overlap():
    assert events.ego_collides(world(agents=[(0, 7, 4.9, 0.0, 0.0, 0.0)]))  # 5 m boxes, 4.9 m apart
    assert not events.ego_collides(world(agents=[(0, 7, 5.1, 0.0, 0.0, 0.0)]))
    assert events.ego_collides(world(agents=[(0, 7, 0.0, 1.99, 0.0, 0.0)]))  # alongside, 2 m boxes
    assert not events.ego_collides(world(agents=[(0, 7, 0.0, 2.01, 0.0, 0.0)]))
    # A car turned 90° whose front-right corner reaches 0.1 m past the ego's front-left corner
    # (its centre 2.5 + 1 - 0.1 m ahead and 1 + 2.5 - 0.1 m left), and the same 0.2 m further out.
    assert events.ego_collides(world(agents=[(0, 7, 3.4, 3.4, np.pi / 2, 0.0)]))
    assert not events.ego_collides(world(agents=[(0, 7, 3.6, 3.6, np.pi / 2, 0.0)]))


def test_the_collision_rule_is_the_polygon_test_on_every_pose():
    # The ego-axis prefilter must never decide otherwise than the separating-axis test alone.
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(300):
        rows = [(k, k, *rng.uniform(-7, 7, 2), rng.uniform(-np.pi, np.pi), 0.0) for k in range(4)]
        w = WorldState(1.0, 10, EgoState(*rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi), 5.0), agents_at(4, rows))
        a = w.agents
        plain = boxes_overlap(w.ego.corners()[None], box_corners(a.xy, a.heading, a.length, a.width)).any()
        assert events.ego_collides(w) == plain
        hits += plain
    assert 50 < hits < 250  # both outcomes, many times


def test_the_ego_box_corners_are_the_geometry_helpers_bit_for_bit():
    rng = np.random.default_rng(3)
    for _ in range(200):
        e = EgoState(*rng.uniform(-300, 300, 2), rng.uniform(-7, 7), 0.0, *rng.uniform(0.5, 6, 2))
        assert np.array_equal(e.corners(), box_corners(e.xy, e.heading, e.length, e.width))


def test_termination_order_and_route_end():
    road, route = straight_road(), straight_route(0.0, 100.0)
    crash = world(x=50.0, y=1.5, agents=[(0, 1, 50.0, 0.0, 0.0, 0.0)])  # in contact and off-road
    assert events.termination(crash, road, route, 30.0, collisions_end=True) is Termination.COLLISION
    assert events.termination(crash, road, route, 30.0, collisions_end=False) is Termination.OFFROAD
    assert events.termination(world(x=99.1), road, route, 30.0, True) is Termination.ROUTE_END
    assert events.termination(world(x=98.9), road, route, 30.0, True) is None
    assert events.termination(world(x=10.0, time=30.0), road, route, 30.0, True) is Termination.TIME_LIMIT
    assert events.route_progress_m(route, np.array([[42.0, 1.0]])) == pytest.approx([42.0])


def test_only_the_time_limit_and_a_simulator_failure_truncate():
    assert {t.value: t.terminates for t in Termination} == {
        "route_end": True, "collision": True, "offroad": True, "time_limit": False, "backend_error": False
    }
    assert Termination("offroad") == "offroad"  # records store the plain string


def test_route_progress_is_the_closest_points_arc_length():
    route = straight_route()
    assert events.route_progress_m(route, np.array([[3.0, 1.5], [-2.0, 0.0]])).tolist() == [3.0, 0.0]
    # on a bent route, the same numbers as the polyline projection, bit for bit
    bent = np.array([[0.0, 0.0], [10.0, 0.0], [17.0, 7.0], [17.0, 20.0], [12.0, 30.0]])
    s = polyline_arclength(bent)
    rng = np.random.default_rng(5)
    points = bent[rng.integers(0, 5, 500)] + rng.normal(0.0, 4.0, (500, 2))
    ours = events.route_progress_m(Route(("a",), bent, s, 0), points)
    assert np.array_equal(ours, project_to_polyline(points, bent, s)[0])
