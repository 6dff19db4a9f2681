"""UniV2X-parity open-loop rules on hand-computed fixtures."""

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from map_sim.metrics import challenge_score
from map_sim.metrics.open_loop import (
    OpenLoopTargets,
    footprint_cells,
    footprint_hits,
    l2_average_up_to,
    l2_per_step,
    point_hits,
    rasterize_polygons_index,
    rasterize_quad_layers,
    score_open_loop,
)
from map_sim.dair.targets import command_from
from map_sim.geometry import box_corners


def box_polygon(x, y, yaw, length, width):
    return box_corners(np.array([x, y]), yaw, length, width)


@pytest.mark.parametrize(
    "row, expected",
    [((3.07, 0.71, 0.89), 0.591), ((2.86, 1.38, 0.61), 0.612), ((2.67, 0.67, 0.46), 0.841), ((2.56, 0.96, 0.39), 0.854)],
)
def test_challenge_score_matches_the_leaderboard(row, expected):
    assert challenge_score(*row) == pytest.approx(expected, abs=5e-4)


def test_l2_conventions_by_hand():
    gt = np.zeros((2, 10, 2))
    pred = np.zeros((2, 10, 2))
    pred[0, :, 0] = np.arange(1, 11)  # sample 0 off by k+1 m at step k
    mask = np.ones((2, 10))
    mask[1, 5:] = 0  # sample 1 has no future after step 5: counts with 0 error
    per = l2_per_step(pred, gt, mask)
    assert per == pytest.approx(np.arange(1, 11) / 2)
    assert l2_average_up_to(per)[2] == pytest.approx((0.5 + 1.0 + 1.5) / 3)


def test_footprint_at_origin_and_clipping_at_the_edge():
    rows, cols = footprint_cells(np.zeros((1, 1, 2)))
    assert rows[0, 0].tolist() == [98, 99, 100, 101] and cols[0, 0].tolist() == [97, 98, 99, 100, 101, 102, 103, 104]
    rows, cols = footprint_cells(np.array([[[49.9, -49.9]]]))  # far front-right corner
    assert cols[0, 0].max() == 199 and rows[0, 0].tolist() == [0, 0, 0, 1]  # 98..101 - 100, clipped


def test_footprint_is_not_rotated_and_shifted_forward():
    grid = np.zeros((1, 200, 200), dtype=bool)
    grid[0, 100, 104] = True  # the footprint's front column at the origin
    assert footprint_hits(grid, np.zeros((1, 1, 2)))[0, 0]
    grid[0, 100, 104], grid[0, 100, 96] = False, True  # just behind its rear edge
    assert not footprint_hits(grid, np.zeros((1, 1, 2)))[0, 0]


def test_point_variant_cell():
    grid = np.zeros((1, 200, 200), dtype=bool)
    grid[0, 99, 109] = True  # trunc((y + 49.75) / 0.5), trunc((x + 49.75) / 0.5) for (5.0, 0.0)
    assert point_hits(grid, np.array([[[5.0, 0.0]]]))[0, 0]


def _targets(occupancy, drivable=None, gt=None, mask=None):
    n = occupancy.shape[0]
    return OpenLoopTargets(
        gt if gt is not None else np.zeros((n, 10, 2)),
        mask if mask is not None else np.ones((n, 10)),
        occupancy,
        drivable if drivable is not None else np.ones((n, 200, 200), dtype=bool),
    )


def test_collision_counts_prediction_hits_and_skips_gt_collisions():
    occ = np.zeros((2, 10, 200, 200), dtype=bool)
    occ[:, :, 98:102, 117:125] = True  # a car 10 m ahead, every step
    occ[1, :, 98:102, 97:105] = True  # sample 1: the GT (at the origin) itself collides
    pred = np.zeros((2, 10, 2))
    pred[:, :, 0] = 10.0  # both predictions drive into the car
    res = score_open_loop(pred, _targets(occ))
    assert res["per_step"]["collision_rate"] == pytest.approx([50.0] * 10)  # 1 of N = 2 counts
    assert res["collision_rate"]["avg"] == pytest.approx(50.0)


def test_missing_future_grid_is_fully_occupied_so_the_step_is_skipped():
    occ = np.zeros((1, 10, 200, 200), dtype=bool)
    occ[0, 9] = True  # no sample s+10
    mask = np.ones((1, 10))
    mask[0, 9] = 0
    res = score_open_loop(np.zeros((1, 10, 2)), _targets(occ, mask=mask))
    assert res["per_step"]["collision_rate"][9] == 0.0


def test_offroad_uses_the_current_drivable_area_and_ignores_the_mask():
    drivable = np.zeros((1, 200, 200), dtype=bool)
    drivable[0, 90:110, :] = True  # a 10 m wide road along x
    pred = np.zeros((1, 10, 2))
    pred[0, 6:, 1] = 8.0  # leaves the road sideways from step 6
    mask = np.zeros((1, 10))  # no future at all: off-road is still scored
    res = score_open_loop(pred, _targets(np.zeros((1, 10, 200, 200), bool), drivable, mask=mask))
    assert res["per_step"]["offroad_rate"] == [0.0] * 6 + [100.0] * 4


def test_polygon_fill_rounds_vertices_to_cells():
    box = box_polygon(0.0, 0.0, 0.0, 4.0, 2.0)  # x in [-2, 2], y in [-1, 1]
    grid = rasterize_polygons_index([box], 50.0, 0.5, 200)
    rows, cols = np.nonzero(grid)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (98, 102, 96, 104)
    far = rasterize_polygons_index([box + 500.0], 50.0, 0.5, 200)
    assert not far.any()


def _cells_touched(polygons, origin, res, size):
    """Reference: each grid point tested against each polygon (vertices rounded to cells) by shapely."""
    cc, rr = np.meshgrid(np.arange(size), np.arange(size))
    out = np.zeros((size, size), dtype=bool)
    for p in polygons:
        out |= shapely.intersects_xy(shapely.make_valid(shapely.Polygon(np.round((p + origin) / res))), cc, rr)
    return out


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(st.tuples(st.floats(-70, 70), st.floats(-70, 70)), min_size=3, max_size=9), min_size=1, max_size=3), st.booleans())
def test_the_scanline_polygon_fill_sets_exactly_the_cells_inside_or_on_a_polygon(rings, star):
    # Star-shaped rings are simple (the scanline path); raw point lists often cross themselves
    # (shapely's make_valid path). Either way a cell is set iff it is in or on some polygon.
    polygons = []
    for ring in rings:
        p = np.array(ring)
        if star:
            p = p[np.argsort(np.arctan2(*(p - p.mean(0)).T[::-1]))]
        polygons.append(p)
    assert np.array_equal(rasterize_polygons_index(polygons, 51.2, 0.512, 200), _cells_touched(polygons, 51.2, 0.512, 200))


def test_vectorised_quad_fill_equals_the_polygon_fill():
    rng = np.random.default_rng(0)
    quads = np.stack([box_polygon(*rng.uniform(-40, 40, 2), rng.uniform(-3, 3), rng.uniform(1, 8), rng.uniform(1, 3)) for _ in range(30)])
    layer = np.arange(30) % 3
    grids = rasterize_quad_layers(quads, layer, 4, 50.0, 0.5, 200)
    for k in range(3):
        assert np.array_equal(grids[k], rasterize_polygons_index(list(quads[layer == k]), 50.0, 0.5, 200))
    assert not grids[3].any()  # a layer no quad is in
    assert not rasterize_quad_layers(np.zeros((0, 4, 2)), np.zeros(0, int), 2, 50.0, 0.5, 200).any()


@pytest.mark.parametrize("y, expected", [(-2.0, 0), (2.0, 1), (1.9, 2)])
def test_command_from_the_last_valid_waypoint(y, expected):
    wp = np.zeros((10, 2))
    wp[3] = (10.0, y)
    mask = np.zeros(10)
    mask[:4] = 1
    assert command_from(wp, mask) == expected
    assert command_from(wp, np.zeros(10)) == 2


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match="predictions shape"):
        score_open_loop(np.zeros((1, 5, 2)), _targets(np.zeros((1, 10, 200, 200), bool)))
