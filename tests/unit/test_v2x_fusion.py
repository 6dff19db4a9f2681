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


def test_received_layers_are_added_to_the_ego_channels_of_the_same_meaning():
    from map_sim.types import CanBus, Observation
    from map_sim.v2x.fusion import ReceivedMessage, fused_bev

    channels = ("agents@-0.0s", "agents@-0.5s", "agents@-1.0s", "road_surface", "lane_markings")
    bev = np.zeros((5, 4, 4), np.uint8)
    bev[0, 0, 0] = 255
    can = CanBus(0.0, 0.0, 0.0, 0.0, 0.0, 2, 0.1)
    assert fused_bev(Observation(0.0, bev, channels, can)) is bev  # nothing received: the BEV itself
    unit_bev = np.zeros((5, 4, 4), np.uint8)
    unit_bev[0, 1, 1] = unit_bev[3, 2, 2] = 255
    boxes = np.zeros((1, 4, 4), np.uint8)
    boxes[0, 3, 3] = 255
    layers = np.zeros((4, 4, 4), np.uint8)  # drivable, divider, crosswalk, boundary
    layers[1, 0, 3] = layers[2, 1, 3] = layers[3, 2, 3] = 255
    messages = (
        ReceivedMessage("bev", "rsu0", 0.0, 0.1, unit_bev, channels),
        ReceivedMessage("boxes", "rsu0", 0.0, 0.1, boxes, ("agents@-0.0s",), np.zeros((1, 7)), np.zeros(1, np.int32)),
        ReceivedMessage("map", "rsu1", 0.0, 0.1, layers, ("drivable", "divider", "crosswalk", "boundary")),
    )
    fused = fused_bev(Observation(0.0, bev, channels, can, v2x=messages))
    assert sorted(map(tuple, np.argwhere(fused[0]))) == [(0, 0), (1, 1), (3, 3)]  # ego, unit BEV, boxes
    assert np.argwhere(fused[3]).tolist() == [[2, 2]]
    assert sorted(map(tuple, np.argwhere(fused[4]))) == [(0, 3), (2, 3)]  # divider and boundary; no crosswalk channel
    assert bev.sum() == 255  # the observation's own BEV is left as it was
