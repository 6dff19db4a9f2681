import numpy as np
import pytest

from map_sim.geometry import Grid, box_corners
from map_sim.observe.bev import (
    PerceptionConfig,
    dropout_mask,
    occlusion_ranges,
    visible_agents,
    visible_mask,
)

GRID = Grid(100, 1.0)


def _cell(x, y):
    row, col, _ = GRID.index(np.array([x, y]))
    return int(row), int(col)


def test_occlusion_shadow_behind_a_vehicle_only():
    car = box_corners(np.array([10.0, 0.0]), 0.0, 5.0, 2.0)[None]
    occ = occlusion_ranges(car)
    vis = visible_mask(GRID, occ, range_m=45.0)
    assert not vis[_cell(20.0, 0.0)]  # behind the car
    assert vis[_cell(5.0, 0.0)]  # between ego and car
    assert vis[_cell(20.0, 10.0)]  # beside the shadow
    assert vis[_cell(-20.0, 0.0)]  # behind the ego
    assert not vis[_cell(0.0, 48.0)]  # beyond range


def test_shadow_across_the_bearing_wraparound():
    car = box_corners(np.array([-10.0, 0.0]), 0.0, 5.0, 2.0)[None]  # straddles ±pi
    vis = visible_mask(GRID, occlusion_ranges(car), range_m=45.0)
    assert not vis[_cell(-20.0, 0.0)] and vis[_cell(20.0, 0.0)]


def test_each_bearing_keeps_the_range_of_its_nearest_occluder():
    # a 2 m wide box whose near face is 10 m ahead, and a 6 m wide one 20 m ahead behind it
    near = box_corners(np.array([11.0, 0.0]), 0.0, 2.0, 2.0)
    far = box_corners(np.array([21.0, 0.0]), 0.0, 2.0, 6.0)
    occ = occlusion_ranges(np.stack([near, far]))
    bins = np.arange(len(occ))
    bearing = (bins + 0.5) / len(occ) * 2 * np.pi - np.pi  # each bin's centre
    tol = 2 * np.pi / len(occ)  # a bin's width: a box shadows every bin its bearings touch
    assert np.allclose(occ[np.abs(bearing) < np.arctan2(1.0, 12.0) - tol], np.hypot(10.0, 1.0))
    wide = (np.abs(bearing) > np.arctan2(1.0, 10.0) + tol) & (np.abs(bearing) < np.arctan2(3.0, 22.0) - tol)
    assert np.allclose(occ[wide], np.hypot(20.0, 3.0))
    assert np.isinf(occ[np.abs(bearing) > np.arctan2(3.0, 20.0) + tol]).all()


def test_vehicle_wholly_behind_another_is_hidden():
    near = box_corners(np.array([10.0, 0.0]), 0.0, 5.0, 3.0)
    far = box_corners(np.array([25.0, 0.0]), 0.0, 5.0, 2.0)
    side = box_corners(np.array([25.0, 15.0]), 0.0, 5.0, 2.0)
    corners = np.stack([near, far, side])
    seen = visible_agents(corners, occlusion_ranges(corners), range_m=50.0)
    assert seen.tolist() == [True, False, True]
    assert visible_agents(corners, occlusion_ranges(corners[:0]), range_m=12.0).tolist() == [True, False, False]


def test_dropout_extremes_and_rate():
    rng = np.random.default_rng(0)
    assert dropout_mask(GRID, 0.0, 4, rng).all()
    assert not dropout_mask(GRID, 1.0, 4, rng).any()
    assert dropout_mask(Grid(400, 1.0), 0.25, 4, rng).mean() == pytest.approx(0.75, abs=0.03)


@pytest.mark.parametrize("field, value", [("dropout", 1.5), ("range_m", -1.0), ("dropout_block_px", 0)])
def test_perception_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        PerceptionConfig(**{field: value})
