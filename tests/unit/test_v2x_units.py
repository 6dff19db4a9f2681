"""Roadside units: junctions found from crossing lanes, a unit at the nearest off-road corner."""

import math

import numpy as np
import pytest
import shapely

from map_sim.types import Lane, RoadMap
from map_sim.v2x.units import RoadsideSpec, junction_centres, place_units


def _road(*centrelines, width=8.0):
    lanes = tuple(
        Lane(f"l{k}", np.asarray(c, float), width, 10.0, shapely.LineString(c).buffer(width / 2, cap_style="flat"))
        for k, c in enumerate(centrelines)
    )
    drivable = shapely.union_all([lane.polygon for lane in lanes])
    return RoadMap("test", lanes, drivable, shapely.MultiLineString([]), drivable.boundary)


def test_a_plus_junction_gets_one_unit_at_a_corner_facing_its_centre():
    # two 8 m roads crossing at (10, 5): the kerb corners are 4 m off each axis
    road = _road([(-40, 5), (60, 5)], [(10, -45), (10, 55)])
    assert junction_centres(road).tolist() == [[10.0, 5.0]]
    (unit,) = place_units(road, RoadsideSpec(height_m=7.0, range_m=55.0))
    offset = unit.xy - np.array([10.0, 5.0])
    # on a diagonal (22.5 deg off the axes), first point outside the road grown by 1 m
    assert abs(offset[0]) > 5.0 and abs(offset[1]) > 5.0 and np.linalg.norm(offset) < 14.0
    assert not road.drivable.buffer(1.0).contains(shapely.Point(unit.xy))
    facing = np.array([math.cos(unit.heading), math.sin(unit.heading)])
    assert facing @ (-offset / np.linalg.norm(offset)) == pytest.approx(1.0)
    assert (unit.height_m, unit.range_m, unit.junction) == (7.0, 55.0, (10.0, 5.0))


def test_two_junctions_get_two_units_and_merging_lanes_none():
    road = _road([(-40, 0), (160, 0)], [(0, -40), (0, 40)], [(100, -40), (100, 40)])
    assert junction_centres(road).tolist() == [[0.0, 0.0], [100.0, 0.0]]
    assert [u.id for u in place_units(road, RoadsideSpec())] == ["rsu0", "rsu1"]
    shallow = _road([(-40, 0), (40, 0)], [(-40, -5), (40, 5)])  # 7 degrees apart: a merge, not a junction
    assert place_units(shallow, RoadsideSpec()) == ()
