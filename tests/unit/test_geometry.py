import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from map_sim.geometry import (
    Grid,
    box_corners,
    boxes_overlap,
    interpolate_polyline,
    polyline_arclength,
    project_to_polyline,
    rasterize_boxes,
    rasterize_world,
    separating_axis_overlap,
    to_local,
    to_parent,
    wrap_angle,
)

coord = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-4 * math.pi, 4 * math.pi, allow_nan=False)
size = st.floats(0.5, 8, allow_nan=False)


def test_box_corners_known_values():
    c = box_corners(np.array([1.0, 2.0]), 0.0, 4.0, 2.0)
    assert c == pytest.approx(np.array([[3, 3], [-1, 3], [-1, 1], [3, 1]]))
    r = box_corners(np.zeros(2), math.pi / 2, 4.0, 2.0)
    assert r[0] == pytest.approx([-1.0, 2.0])  # front-left now points +y, left -x


@settings(max_examples=300, deadline=None)
@given(coord, coord, angle, size, size, coord, coord, angle, size, size)
def test_boxes_overlap_agrees_with_shapely(x1, y1, h1, l1, w1, x2, y2, h2, l2, w2):
    a = box_corners(np.array([x1, y1]), h1, l1, w1)
    b = box_corners(np.array([x2, y2]) / 5, h2, l2, w2)  # bring boxes close enough to matter
    expected = shapely.Polygon(a).intersection(shapely.Polygon(b)).area > 1e-9
    got = bool(boxes_overlap(a, b))
    if expected:
        assert got
    elif got:  # SAT counts touching as overlap; shapely's area is then ~0
        assert shapely.Polygon(a).distance(shapely.Polygon(b)) < 1e-9


def test_boxes_overlap_broadcasts():
    a = box_corners(np.zeros((3, 2)), np.zeros(3), np.full(3, 4.0), np.full(3, 2.0))
    b = box_corners(np.array([[3.0, 0.0], [5.0, 0.0]]), np.zeros(2), np.full(2, 4.0), np.full(2, 2.0))
    assert boxes_overlap(a[:, None], b[None]).shape == (3, 2)
    assert boxes_overlap(a[0], b).tolist() == [True, False]


def test_the_circle_prefilter_gives_the_full_tests_answers():
    rng = np.random.default_rng(3)
    a = box_corners(rng.uniform(-30, 30, (40, 2)), rng.uniform(-4, 4, 40), rng.uniform(0.5, 8, 40), rng.uniform(0.5, 3, 40))
    b = box_corners(rng.uniform(-30, 30, (50, 2)), rng.uniform(-4, 4, 50), rng.uniform(0.5, 8, 50), rng.uniform(0.5, 3, 50))
    b[7] = np.nan  # an unused agent slot overlaps nothing
    got = boxes_overlap(a[:, None], b[None])
    assert got.shape == (40, 50) and 0 < got.sum() < got.size  # some pairs overlap, most do not
    assert (got == separating_axis_overlap(a[:, None], b[None])).all() and not got[:, 7].any()


def test_boxes_that_only_touch_overlap():
    square = box_corners(np.zeros(2), 0.0, 2.0, 2.0)
    edge = box_corners(np.array([2.0, 0.0]), 0.0, 2.0, 2.0)  # shares the edge x = 1
    corner = box_corners(np.array([2.0, 2.0]), 0.0, 2.0, 2.0)  # shares the corner (1, 1) on the centres' line
    apart = box_corners(np.array([2.0 + 1e-6, 2.0]), 0.0, 2.0, 2.0)
    assert boxes_overlap(square, edge) and boxes_overlap(square, corner) and not boxes_overlap(square, apart)


@given(coord, coord, angle, coord, coord)
def test_local_parent_round_trip(px, py, h, ox, oy):
    p = np.array([px, py])
    o = np.array([ox, oy])
    assert to_parent(to_local(p, o, h), o, h) == pytest.approx(p, abs=1e-9)


def test_to_local_axes():
    # Ego at (1, 1) facing +y: a point at (1, 3) is 2 m ahead, (0, 1) is 1 m to the left.
    assert to_local(np.array([[1.0, 3.0], [0.0, 1.0]]), np.array([1.0, 1.0]), math.pi / 2) == pytest.approx(
        np.array([[2.0, 0.0], [0.0, 1.0]])
    )


def test_wrap_angle():
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-math.pi) == pytest.approx(-math.pi)


def test_project_and_interpolate_polyline():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    s = polyline_arclength(line)
    assert s.tolist() == [0.0, 10.0, 20.0]
    proj, lat = project_to_polyline(np.array([[5.0, 1.0], [11.0, 5.0]]), line, s)
    assert proj == pytest.approx([5.0, 15.0]) and lat == pytest.approx([1.0, -1.0])
    assert interpolate_polyline(line, s, np.array([15.0, 25.0])) == pytest.approx(np.array([[10, 5], [10, 15]]))


def test_grid_orientation_and_index():
    g = Grid(200, 0.512)
    x, y = g.cell_centres
    assert x[0, 0] > 0 and y[0, 0] > 0  # row 0 ahead, column 0 left
    row, col, inside = g.index(np.array([[0.0, 0.0], [51.0, 51.0], [-60.0, 0.0]]))
    assert (row[:2].tolist(), col[:2].tolist()) == ([100, 0], [100, 0])
    assert inside.tolist() == [True, True, False]


def test_rasterize_boxes_area_and_position():
    g = Grid(100, 0.5)
    box = box_corners(np.array([10.0, -5.0]), 0.3, 5.0, 2.0)
    r = rasterize_boxes(g, box[None])
    assert r.sum() * 0.25 == pytest.approx(10.0, rel=0.15)
    row, col, _ = g.index(np.array([10.0, -5.0]))
    assert r[row, col]
    assert not rasterize_boxes(g, np.zeros((0, 4, 2))).any()
    layered = rasterize_boxes(g, np.stack([box, box + np.array([5.0, 10.0])]), np.array([1, 1]), 3)
    assert layered.shape == (3, 100, 100) and not layered[[0, 2]].any()
    assert layered[1].sum() == 2 * r.sum()


def _cells_inside(grid, corners):
    """Reference: every cell of the grid tested against every box by the half-plane rule."""
    x, y = grid.cell_centres
    edges = corners[:, [1, 2, 3, 0]] - corners
    inside = np.ones((len(corners), grid.size, grid.size), dtype=bool)
    for e in range(4):
        ex, ey = edges[:, e, 0, None, None], edges[:, e, 1, None, None]
        px, py = corners[:, e, 0, None, None], corners[:, e, 1, None, None]
        inside &= ex * (y - py) - ey * (x - px) >= 0
    return inside


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-70, 70), st.floats(-70, 70), angle, st.floats(0.2, 15), st.floats(0.2, 4)), min_size=1, max_size=12),
    st.integers(1, 3),
)
def test_rasterize_boxes_sets_exactly_the_cells_whose_centre_is_inside(boxes, n_layers):
    # boxes anywhere: inside, straddling the edge of and wholly outside the 51.2 m grid
    g = Grid()
    b = np.array(boxes)
    corners = box_corners(b[:, :2], b[:, 2], b[:, 3], b[:, 4])
    layer = np.arange(len(b)) % n_layers
    expected = np.zeros((n_layers, g.size, g.size), dtype=bool)
    for k, cells in enumerate(_cells_inside(g, corners)):
        expected[layer[k]] |= cells
    assert np.array_equal(rasterize_boxes(g, corners, layer, n_layers), expected)
    assert np.array_equal(rasterize_boxes(g, corners), expected.any(0))


def test_crop_bits_is_the_raster_sampled_at_every_rotated_cell_centre():
    from map_sim.observe.map_mask import crop_bits

    rng = np.random.default_rng(7)
    layers = {"a": shapely.Point(0, 0).buffer(30), "b": shapely.box(-40, -5, 40, 5), "c": shapely.box(10, 10, 12, 60)}
    raster = rasterize_world(layers, (-40.0, -30.0, 40.0, 60.0), 0.5)
    g = Grid(64, 0.8)
    a = g.axis
    for x, y, h in zip(rng.uniform(-80, 80, 40), rng.uniform(-80, 80, 40), rng.uniform(-7, 7, 40)):
        c, s = np.cos(h), np.sin(h)
        wx = (x + c * a)[:, None] - (s * a)[None, :]
        wy = (y + s * a)[:, None] + (c * a)[None, :]
        assert np.array_equal(crop_bits(raster, g, x, y, h), raster.sample_xy(wx, wy))


def test_rasterize_world_packs_layers():
    layers = {"a": shapely.box(0, 0, 10, 10), "b": shapely.box(5, 5, 20, 20), "c": shapely.Polygon()}
    r = rasterize_world(layers, (0.0, 0.0, 20.0, 20.0), 1.0)
    assert r.bits.shape == (22, 22)  # with its one-cell empty border
    assert not r.bits[[0, -1]].any() and not r.bits[:, [0, -1]].any()
    assert (r.bits & 1).sum() == 100 and ((r.bits >> 1) & 1).sum() == 225 and not (r.bits & 4).any()
    assert r.sample(np.array([[7.5, 7.5], [2.5, 2.5], [-5.0, 0.0]])).tolist() == [3, 1, 0]
    with pytest.raises(ValueError, match="8 layers"):
        rasterize_world({str(k): shapely.Polygon() for k in range(9)}, (0, 0, 1, 1), 1.0)
