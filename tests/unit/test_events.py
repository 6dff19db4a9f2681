"""The event rules on a hand-built straight road (lane edge at |y| = 2 m, ego box 5 × 2 m)."""

import numpy as np
import pytest

from map_sim import events
from map_sim.events import Termination
from map_sim.types import EgoState, WorldState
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
