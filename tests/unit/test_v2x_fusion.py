"""Unit-frame payloads moved into the ego frame."""

import math

import numpy as np
import pytest

from map_sim.geometry import Grid
from map_sim.types import EgoState
from map_sim.v2x.fusion import boxes_to_ego, raster_to_ego
from map_sim.v2x.units import RoadsideUnit

UNIT = RoadsideUnit("rsu0", 10.0, 0.0, math.pi / 2, 6.0, 60.0, (0.0, 0.0))  # at (10, 0) facing +y


def test_a_box_lands_where_it_is_in_the_world_seen_from_the_ego():
    # an agent at world (10, 5) heading +x at 3 m/s: in the unit's frame 5 m ahead, heading -90 deg
    box = np.array([[5.0, 0.0, -math.pi / 2, 4.0, 2.0, 0.0, -3.0]], np.float32)
    ego = EgoState(0.0, 5.0, 0.0, 0.0)  # at world (0, 5) facing +x: the agent is 10 m ahead
    got = boxes_to_ego(box, UNIT, ego)[0]
    assert got == pytest.approx([10.0, 0.0, 0.0, 4.0, 2.0, 3.0, 0.0], abs=1e-6)
    turned = boxes_to_ego(box, UNIT, EgoState(0.0, 5.0, math.pi / 2, 0.0))[0]  # ego facing +y: agent on its right
    assert turned == pytest.approx([0.0, -10.0, -math.pi / 2, 4.0, 2.0, 0.0, -3.0], abs=1e-6)


def test_a_raster_is_resampled_onto_the_ego_grid():
    grid = Grid(size=20, resolution=1.0)  # cells of 1 m, 20 m across
    raster = np.zeros((1, 20, 20), np.uint8)
    row, col, _ = grid.index(np.array([5.5, 0.5]))  # the cell 5.5 m ahead of the unit, 0.5 m left
    raster[0, row, col] = 1
    # that cell's centre is world (9.5, 5.5) (forward of the unit is +y, its left -x): for an
    # ego at (0, 5) facing +x, 9.5 m ahead and 0.5 m left, the centre of its row 0, column 9
    got = raster_to_ego(raster, grid, UNIT, EgoState(0.0, 5.0, 0.0, 0.0))
    assert got.sum() == 1 and tuple(np.argwhere(got[0])[0]) == (0, 9)
    far = EgoState(500.0, 0.0, 0.0, 0.0)  # no overlap with the unit's grid: nothing
    assert raster_to_ego(raster, grid, UNIT, far).sum() == 0
