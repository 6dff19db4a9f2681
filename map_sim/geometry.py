"""Planar geometry: SE(2) transforms, oriented boxes, polylines, grids and rasterisation.

Angles in radians, lengths in metres. Array code is vectorised over leading axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def rotation(heading: np.ndarray | float) -> np.ndarray:
    """(..., 2, 2) rotation matrices taking frame-local vectors into the parent frame."""
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def to_local(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """Points (..., 2) in the parent frame -> the frame at ``origin`` (2,) rotated by ``heading``."""
    c, s = np.cos(heading), np.sin(heading)
    d = np.asarray(points, dtype=float) - origin
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def to_parent(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """Inverse of ``to_local``."""
    c, s = np.cos(heading), np.sin(heading)
    p = np.asarray(points, dtype=float)
    return np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], -1) + origin


def box_corners(
    xy: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray
) -> np.ndarray:
    """Oriented box corners (..., 4, 2), counter-clockwise from front-left.

    xy (..., 2) box centres, heading (...), length/width (...) full extents.
    """
    xy, heading = np.asarray(xy, float), np.asarray(heading, float)
    half_l = np.asarray(length, float) / 2
    half_w = np.asarray(width, float) / 2
    sign_l = np.array([1.0, -1.0, -1.0, 1.0])
    sign_w = np.array([1.0, 1.0, -1.0, -1.0])
    local_x = half_l[..., None] * sign_l  # (..., 4)
    local_y = half_w[..., None] * sign_w
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    return np.stack([c * local_x - s * local_y, s * local_x + c * local_y], -1) + xy[..., None, :]


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis test for convex quadrilaterals a, b (..., 4, 2), broadcast; -> (...) bool.

    Touching edges count as overlap (a closed-set test, as a polygon intersection would).
    Pairs whose bounding circles are apart cannot overlap and are settled by that alone: in a
    planner's conflict check most pairs are far apart, so the full test runs on the rest only
    (the same answers as ``separating_axis_overlap`` on every pair; benchmarks/bench_boxes_overlap.py).
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    centre_a, centre_b = a.mean(-2), b.mean(-2)  # on the inputs' own shapes, before broadcasting
    radius_a = np.sqrt(((a - centre_a[..., None, :]) ** 2).sum(-1).max(-1))
    radius_b = np.sqrt(((b - centre_b[..., None, :]) ** 2).sum(-1).max(-1))
    reach = (radius_a + radius_b) ** 2
    near = ((centre_a - centre_b) ** 2).sum(-1) <= reach * (1 + 1e-9) + 1e-12  # a hair wide: never misses a touch
    a, b = np.broadcast_arrays(a, b)
    near = np.broadcast_to(near, a.shape[:-2])
    out = np.zeros(a.shape[:-2], dtype=bool)
    out[near] = separating_axis_overlap(a[near], b[near])
    return out


def separating_axis_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The separating-axis test itself on every pair of a, b (..., 4, 2), broadcast; -> (...) bool."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    overlap = np.ones(a.shape[:-2], dtype=bool)
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=-2) - poly  # (..., 4, 2)
        normals = np.stack([-edges[..., 1], edges[..., 0]], -1)
        for k in range(2):  # a box has two distinct edge directions
            n = normals[..., k, :][..., None, :]  # (..., 1, 2)
            pa = (a * n).sum(-1)
            pb = (b * n).sum(-1)
            overlap &= (pa.max(-1) >= pb.min(-1)) & (pb.max(-1) >= pa.min(-1))
    return overlap


def polyline_arclength(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) of a polyline (N, 2), starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def resample_polyline(points: np.ndarray, step: float, min_points: int = 2) -> np.ndarray:
    """``points`` (N, 2) resampled evenly by arc length, at most ``step`` m apart (and at
    least ``min_points`` points)."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    n = max(min_points, int(np.ceil(s[-1] / step)) + 1)
    target = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(target, s, points[:, 0]), np.interp(target, s, points[:, 1])], -1)


def project_to_polyline(
    points: np.ndarray, line: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Arc length of the closest point on ``line`` (N, 2) with arc lengths ``s`` (N,).

    points (P, 2) -> (s_proj (P,), lateral distance (P,) m, signed positive to the left).
    """
    points = np.atleast_2d(points)
    a, b = line[:-1], line[1:]  # (S, 2)
    d = b - a
    seg_len2 = np.maximum((d**2).sum(-1), 1e-12)
    rel = points[:, None, :] - a[None]  # (P, S, 2)
    u = np.clip((rel * d).sum(-1) / seg_len2, 0.0, 1.0)  # (P, S)
    foot = a[None] + u[..., None] * d[None]
    dist2 = ((points[:, None, :] - foot) ** 2).sum(-1)
    k = dist2.argmin(axis=1)
    rows = np.arange(len(points))
    cross = d[k, 0] * rel[rows, k, 1] - d[k, 1] * rel[rows, k, 0]
    s_proj = s[k] + u[rows, k] * np.sqrt(seg_len2[k])
    return s_proj, np.sign(cross) * np.sqrt(dist2[rows, k])


def interpolate_polyline(line: np.ndarray, s: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Points (Q, 2) at arc lengths ``query`` (Q,), extrapolating along the end segments."""
    query = np.asarray(query, float)
    k = np.clip(np.searchsorted(s, query, side="right") - 1, 0, len(s) - 2)
    seg = np.maximum(s[k + 1] - s[k], 1e-12)
    u = (query - s[k]) / seg
    return line[k] + u[:, None] * (line[k + 1] - line[k])


def polyline_heading(line: np.ndarray, s: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Tangent heading (Q,) rad at arc lengths ``query``."""
    k = np.clip(np.searchsorted(s, np.asarray(query, float), side="right") - 1, 0, len(s) - 2)
    d = line[k + 1] - line[k]
    return np.arctan2(d[:, 1], d[:, 0])


@dataclass(frozen=True)
class Grid:
    """An ego-centred raster: ``size`` × ``size`` cells of ``resolution`` m.

    Row 0 is farthest ahead (x = +half_extent), column 0 farthest left (y = +half_extent), so an
    image shows the scene with the ego driving up the page.
    """

    size: int = 200
    resolution: float = 0.512

    @property
    def half_extent(self) -> float:
        return self.size * self.resolution / 2

    @cached_property
    def axis(self) -> np.ndarray:
        """(size,) m: the ego-frame x of each row's centres, which is also the y of each column's."""
        return self.half_extent - (np.arange(self.size) + 0.5) * self.resolution

    @cached_property
    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x (H, W) and y (H, W) of every cell centre in the ego frame."""
        return np.meshgrid(self.axis, self.axis, indexing="ij")

    @cached_property
    def polar(self) -> tuple[np.ndarray, np.ndarray]:
        """Range (H, W) m and bearing (H, W) rad of every cell centre from the ego."""
        x, y = self.cell_centres
        return np.hypot(x, y), np.arctan2(y, x)

    def index(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ego-frame points (..., 2) -> row, col (int) and an in-grid mask."""
        row = np.floor((self.half_extent - points[..., 0]) / self.resolution).astype(np.int64)
        col = np.floor((self.half_extent - points[..., 1]) / self.resolution).astype(np.int64)
        inside = (row >= 0) & (row < self.size) & (col >= 0) & (col < self.size)
        return row, col, inside


def rasterize_boxes(
    grid: Grid, corners: np.ndarray, layer: np.ndarray | None = None, n_layers: int | None = None
) -> np.ndarray:
    """Fill convex quadrilaterals (N, 4, 2, ego frame, counter-clockwise) into a bool raster:
    a cell is set where its centre lies inside (left of or on every edge).

    Returns (H, W), or (n_layers, H, W) with box k drawn into layer ``layer[k]`` when given.
    Each box tests only the cells of its bounding box, in one compiled loop
    (``raster_kernels.fill_boxes``).
    """
    from map_sim import raster_kernels  # numba: imported on first use

    layered = layer is not None
    out = np.zeros((n_layers if layered else 1, grid.size, grid.size), dtype=bool)
    if len(corners):
        layer = np.zeros(len(corners), dtype=np.int64) if layer is None else np.asarray(layer, dtype=np.int64)
        box = np.ascontiguousarray(corners, dtype=float)
        raster_kernels.fill_boxes(out, box, layer, float(grid.half_extent), float(grid.resolution))
    return out if layered else out[0]


@dataclass(frozen=True)
class WorldRaster:
    """Map layers rasterised once in the world frame and packed one bit per layer.

    ``bits`` (H, W) uint8: bit k is layer k; cell (i, j) has centre
    (x0 + (j + 0.5) res, y0 + (i + 0.5) res). The outermost rows and columns are always 0,
    so clipping an index to the raster reads 0 for every point outside it.
    """

    bits: np.ndarray
    x0: float
    y0: float
    resolution: float
    layers: tuple[str, ...]

    def sample(self, points: np.ndarray) -> np.ndarray:
        """Packed bits at world points (..., 2), nearest cell; 0 outside the raster."""
        return self.sample_xy(points[..., 0], points[..., 1])

    def sample_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """As ``sample`` for coordinate arrays x, y of one shape (``map_mask.crop_bits`` is this at
        every cell of a grid, compiled)."""
        h, w = self.bits.shape
        inv = 1.0 / self.resolution
        # Truncation, not floor: they differ only on (-1, 0), which the clip sends to 0 either way.
        j = ((x - self.x0) * inv).astype(np.int64)
        i = ((y - self.y0) * inv).astype(np.int64)
        np.clip(j, 0, w - 1, out=j)
        np.clip(i, 0, h - 1, out=i)
        i *= w
        i += j
        return self.bits.ravel().take(i)


def rasterize_world(
    layers: dict[str, shapely.Geometry], bounds: tuple[float, float, float, float], resolution: float
) -> WorldRaster:
    """Rasterise geometries (one per layer, at most 8) over ``bounds`` (minx, miny, maxx, maxy).

    A cell is set where its centre lies in the geometry; line layers should be buffered to a
    width first. Costs O(cells) per layer via shapely's prepared ``contains_xy``.
    """
    if len(layers) > 8:
        raise ValueError(f"at most 8 layers fit one byte, got {len(layers)}")
    # One empty cell of border on every side (see WorldRaster).
    minx, miny = bounds[0] - resolution, bounds[1] - resolution
    maxx, maxy = bounds[2] + resolution, bounds[3] + resolution
    w = int(np.ceil((maxx - minx) / resolution))
    h = int(np.ceil((maxy - miny) / resolution))
    xs = minx + (np.arange(w) + 0.5) * resolution
    ys = miny + (np.arange(h) + 0.5) * resolution
    gx, gy = np.meshgrid(xs, ys)
    bits = np.zeros((h, w), dtype=np.uint8)
    for k, geom in enumerate(layers.values()):
        if geom is None or geom.is_empty:
            continue
        shapely.prepare(geom)
        # Only test cells inside the geometry's bounding box.
        gminx, gminy, gmaxx, gmaxy = geom.bounds
        j0, j1 = np.clip(np.floor((np.array([gminx, gmaxx]) - minx) / resolution).astype(int) + [0, 1], 1, w - 1)
        i0, i1 = np.clip(np.floor((np.array([gminy, gmaxy]) - miny) / resolution).astype(int) + [0, 1], 1, h - 1)
        inside = shapely.contains_xy(geom, gx[i0:i1, j0:j1], gy[i0:i1, j0:j1])
        bits[i0:i1, j0:j1] |= inside.astype(np.uint8) << k
    return WorldRaster(bits, minx, miny, resolution, tuple(layers))
