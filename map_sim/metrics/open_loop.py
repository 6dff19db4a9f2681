"""Open-loop planning metrics with UniV2X parity (``shared/spec/openloop-dair-v2x.md``).

All functions are vectorised over samples. Shapes: N samples, T = 10 future steps,
grids G = 200 × 200 indexed [row = y, col = x]. Coordinates are the vehicle LiDAR frame of
each sample (x forward, y left, m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

OCC_SIZE = 200
OCC_RES = 0.5  # m per cell of the occupancy grid over x, y in [-50, 50]
DRIVABLE_RES = 0.512  # m per cell of the drivable raster (102.4 m patch at 200 px)
REPORT_STEPS = (4, 6, 8)  # 0-based indices of 2.5 s, 3.5 s, 4.5 s
REPORT_NAMES = ("2.5s", "3.5s", "4.5s")
FOOTPRINT_ROWS = np.arange(98, 102)  # 4.084 m × 1.85 m, 0.5 m forward, axis-aligned
FOOTPRINT_COLS = np.arange(97, 105)
VEHICLE_TYPES = ("Car", "Truck", "Van", "Bus", "Cyclist", "Motorcyclist", "Tricyclist", "Barrowlist")

# MEIS @ CVPR 2025 Track 2 (as stated in the MAP paper): reference and range per measure.
SCORE_REF = {"l2": 3.5, "col": 2.0, "off": 2.5}
SCORE_RANGE = {"l2": 1.0, "col": 1.5, "off": 2.5}
SCORE_WEIGHT = {"l2": 0.5, "col": 0.25, "off": 0.25}


def challenge_score(l2_m: float, collision_pct: float, offroad_pct: float) -> float:
    """Leaderboard score from the Avg L2 (m), collision rate (%) and off-road rate (%)."""
    values = {"l2": l2_m, "col": collision_pct, "off": offroad_pct}
    return float(sum(SCORE_WEIGHT[k] * (SCORE_REF[k] - v) / SCORE_RANGE[k] for k, v in values.items()))


def l2_per_step(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """UniAD convention: (T,) mean over all N samples of the masked error at each step, m.

    pred, gt (N, T, 2); mask (N, T). A masked step contributes 0 but still counts in N.
    """
    return np.sqrt((((pred - gt) ** 2).sum(-1)) * mask).mean(0)


def l2_average_up_to(per_step: np.ndarray) -> np.ndarray:
    """ST-P3/VAD convention: the mean of the per-step L2 up to and including each step."""
    return np.cumsum(per_step) / np.arange(1, len(per_step) + 1)


def footprint_cells(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows (..., 4) and cols (..., 8) of the ego footprint at waypoints (..., 2), clipped."""
    dy = np.floor(2 * points[..., 1]).astype(np.int64)
    dx = np.floor(2 * points[..., 0]).astype(np.int64)
    rows = np.clip(FOOTPRINT_ROWS + dy[..., None], 0, OCC_SIZE - 1)
    cols = np.clip(FOOTPRINT_COLS + dx[..., None], 0, OCC_SIZE - 1)
    return rows, cols


def footprint_values(grid: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, T, 4, 8) cells of grid (N, T, G, G), or (N, G, G) shared by every step, under the
    footprint at points (N, T, 2)."""
    rows, cols = footprint_cells(points)  # (N, T, 4), (N, T, 8)
    n, t = points.shape[:2]
    ni = np.arange(n)[:, None, None, None]
    if grid.ndim == 3:
        return grid[ni, rows[..., :, None], cols[..., None, :]]
    return grid[ni, np.arange(t)[None, :, None, None], rows[..., :, None], cols[..., None, :]]


def footprint_hits(grid: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, T) whether the footprint at points touches a True cell of grid."""
    return footprint_values(grid, points).any((-1, -2))


def footprint_leaves(drivable: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, T) whether the footprint touches a cell outside ``drivable`` (N, G, G): the
    footprint test against (1 - drivable), without negating whole grids."""
    return ~footprint_values(drivable, points).all((-1, -2))


def point_hits(grid: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, T) the point variant: the single cell (trunc((y+49.75)/0.5), trunc((x+49.75)/0.5))."""
    row = np.clip(np.trunc((points[..., 1] + 49.75) / OCC_RES).astype(np.int64), 0, OCC_SIZE - 1)
    col = np.clip(np.trunc((points[..., 0] + 49.75) / OCC_RES).astype(np.int64), 0, OCC_SIZE - 1)
    n, t = points.shape[:2]
    if grid.ndim == 3:
        return grid[np.arange(n)[:, None], row, col]
    return grid[np.arange(n)[:, None], np.arange(t)[None], row, col]


def rasterize_polygons_index(polygons: list[np.ndarray], origin: float, res: float, size: int) -> np.ndarray:
    """(size, size) bool [row = y, col = x]: polygons (each (P, 2) x, y in m) filled on a grid
    whose cell (r, c) is centred at index coordinates; a vertex p maps to round((p + origin)/res).

    Integer cells inside or on the boundary of any polygon are set. Valid rings are filled
    exactly by scanlines, all in one pass (``_fill_rings``); an invalid one (self-crossing
    after rounding) takes shapely's ``make_valid`` and a prepared ``intersects_xy`` over its
    bounding window.
    """
    out = np.zeros((size, size), dtype=bool)
    simple = []
    for p in polygons:
        if len(p) < 3:
            continue
        ring = np.round((np.asarray(p, float) + origin) / res)
        shape = shapely.Polygon(ring)
        if shape.is_valid:
            simple.append(ring)
            continue
        shape = shapely.make_valid(shape)
        window = None if shape.is_empty else _window(shape.bounds, size)
        if window is None:
            continue
        (r0, r1), (c0, c1) = window
        shapely.prepare(shape)
        cc, rr = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
        out[r0 : r1 + 1, c0 : c1 + 1] |= shapely.intersects_xy(shape, cc, rr)
    _fill_rings(out, simple)
    return out


def _window(bounds: tuple[float, float, float, float], size: int) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """Rows and columns (inclusive) of the grid within ``bounds`` (minx, miny, maxx, maxy)."""
    minx, miny, maxx, maxy = bounds
    c0, c1 = max(0, int(np.floor(minx))), min(size - 1, int(np.ceil(maxx)))
    r0, r1 = max(0, int(np.floor(miny))), min(size - 1, int(np.ceil(maxy)))
    return None if c0 > c1 or r0 > r1 else ((r0, r1), (c0, c1))


def _fill_rings(out: np.ndarray, rings: list[np.ndarray]) -> None:
    """Set the integer cells of ``out`` (size, size) inside or on any of the simple polygons
    ``rings`` (each (P, 2) integer (col, row) vertices), all rings in one pass.

    Exact: boundary cells are the integer points of each edge (gcd steps). Inside, each grid
    row crosses a ring's edges (taken half-open in y) an even number of times; sorted by x,
    crossings pair up into spans, and a span from x_in to x_out covers the cells
    floor(x_in) + 1 .. floor(x_out). A crossing's x is a fraction with denominator |dy| <= the
    grid size, so a cell off the boundary is never within rounding error of one.
    """
    if not rings:
        return
    size = len(out)
    a = np.concatenate(rings)
    b = np.concatenate([np.roll(ring, -1, axis=0) for ring in rings])
    owner = np.repeat(np.arange(len(rings)), [len(ring) for ring in rings])  # ring of each edge
    # Crossings: an edge crosses the integer rows r with min y <= r < max y (within the grid).
    first = np.clip(np.minimum(a[:, 1], b[:, 1]), 0, size).astype(int)
    n = np.clip(np.maximum(a[:, 1], b[:, 1]), 0, size).astype(int) - first
    edge = np.repeat(np.arange(len(a)), n)
    row = first[edge] + np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    ae, be = a[edge], b[edge]
    x = ae[:, 0] + (row - ae[:, 1]) * (be[:, 0] - ae[:, 0]) / (be[:, 1] - ae[:, 1])
    order = np.lexsort((x, row, owner[edge]))  # by ring, then row, then x: spans are pairs
    row, x = row[order][0::2], (x[order][0::2], x[order][1::2])
    lo = np.clip(np.floor(x[0]).astype(int) + 1, 0, size)
    hi = np.clip(np.floor(x[1]).astype(int) + 1, 0, size)  # one past the span's last cell
    # Spans summed into per-row coverage: +1 where one starts, -1 one past where it ends.
    keep = lo < hi
    starts = np.bincount(row[keep] * (size + 1) + lo[keep], minlength=size * (size + 1))
    ends = np.bincount(row[keep] * (size + 1) + hi[keep], minlength=size * (size + 1))
    coverage = np.cumsum((starts - ends).reshape(size, size + 1), axis=1)[:, :size]
    out |= coverage > 0
    # Boundary: every integer point on every edge.
    d = (b - a).astype(int)
    steps = np.gcd(np.abs(d[:, 0]), np.abs(d[:, 1]))
    counts = steps + 1
    edge = np.repeat(np.arange(len(a)), counts)
    k = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    pts = a[edge].astype(int) + k[:, None] * (d[edge] // np.maximum(steps[edge], 1)[:, None])
    on = (pts[:, 0] >= 0) & (pts[:, 0] < size) & (pts[:, 1] >= 0) & (pts[:, 1] < size)
    out[pts[on, 1], pts[on, 0]] = True


def rasterize_quad_layers(quads: np.ndarray, layer: np.ndarray, layers: int, origin: float, res: float, size: int) -> np.ndarray:
    """(layers, size, size) bool: each convex quadrilateral (M, 4, 2) filled into its grid
    ``layer`` (M,) int as ``rasterize_polygons_index`` fills a polygon, all in one vectorised
    pass over a fixed window per quad (the occupancy hot path: a sample's future steps)."""
    out = np.zeros((layers, size, size), dtype=bool)
    if len(quads) == 0:
        return out
    idx = np.round((np.asarray(quads, float) + origin) / res)  # (M, 4, 2) as (x=col, y=row)
    lo = np.floor(idx.min(1)).astype(int)  # (M, 2)
    span = int(np.ceil((idx.max(1) - idx.min(1)).max())) + 1
    offs = np.arange(span)
    cols = lo[:, 0, None, None] + offs[None, None, :]  # (M, 1, K)
    rows = lo[:, 1, None, None] + offs[None, :, None]  # (M, K, 1)
    edges = np.roll(idx, -1, axis=1) - idx
    cross = [edges[:, e, 0, None, None] * (rows - idx[:, e, 1, None, None])
             - edges[:, e, 1, None, None] * (cols - idx[:, e, 0, None, None]) for e in range(4)]
    cross = np.stack(np.broadcast_arrays(*cross))  # (4, M, K, K)
    inside = (cross >= -1e-9).all(0) | (cross <= 1e-9).all(0)  # either orientation
    rows, cols = np.broadcast_arrays(rows, cols)
    inside &= (rows >= 0) & (rows < size) & (cols >= 0) & (cols < size)
    layer = np.broadcast_to(np.asarray(layer)[:, None, None], inside.shape)
    out[layer[inside], rows[inside], cols[inside]] = True
    return out


@dataclass(frozen=True)
class OpenLoopTargets:
    """Ground truth for N samples, computed once and scored against any number of prediction
    sets: gt (N, T, 2), mask (N, T), occupancy (N, T, G, G) bool, drivable (N, G, G) bool."""

    gt: np.ndarray
    mask: np.ndarray
    occupancy: np.ndarray
    drivable: np.ndarray

    def __len__(self) -> int:
        return len(self.gt)


def score_open_loop(pred: np.ndarray, targets: OpenLoopTargets) -> dict:
    """Every open-loop measure for predictions (N, T, 2): per-step arrays, the three reported
    steps and Avg (L2 m, rates %), both L2 conventions, box and point collision, off-road,
    and the challenge score from the box-collision Avg."""
    pred = np.asarray(pred, float)
    if pred.shape != targets.gt.shape:
        raise ValueError(f"predictions shape {pred.shape}, expected {targets.gt.shape}")
    n = len(targets)
    l2 = l2_per_step(pred, targets.gt, targets.mask)
    gt_col = footprint_hits(targets.occupancy, targets.gt)
    col_box = (footprint_hits(targets.occupancy, pred) & ~gt_col).sum(0) / n * 100
    gt_col_pt = point_hits(targets.occupancy, targets.gt)
    col_point = (point_hits(targets.occupancy, pred) & ~gt_col_pt).sum(0) / n * 100
    gt_off = footprint_leaves(targets.drivable, targets.gt)
    off = (footprint_leaves(targets.drivable, pred) & ~gt_off).sum(0) / n * 100
    report = {
        "l2": _report(l2),
        "l2_avg_up_to": _report(l2_average_up_to(l2)),
        "collision_rate": _report(col_box),
        "collision_rate_point": _report(col_point),
        "offroad_rate": _report(off),
    }
    return {
        "frames": n,
        **report,
        "per_step": {
            "l2": l2.tolist(),
            "l2_avg_up_to": l2_average_up_to(l2).tolist(),
            "collision_rate": col_box.tolist(),
            "collision_rate_point": col_point.tolist(),
            "offroad_rate": off.tolist(),
        },
        "score": challenge_score(report["l2"]["avg"], report["collision_rate"]["avg"], report["offroad_rate"]["avg"]),
    }


def _report(per_step: np.ndarray) -> dict:
    values = {name: float(per_step[k]) for name, k in zip(REPORT_NAMES, REPORT_STEPS)}
    values["avg"] = float(np.mean([per_step[k] for k in REPORT_STEPS]))
    return values
