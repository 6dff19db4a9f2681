"""Compiled inner loops of the rasters built at every planner call (numba): the map crop and
the filling of boxes.

Each loop computes, cell by cell, the same float operations in the same order as the numpy
expressions it replaced, so its output is bit for bit theirs (``tests/unit/test_geometry.py``
checks both against references). In numpy each operation was a pass over the whole raster
with a temporary array; a loop does all of them in one pass over the cells.

Imported lazily (``geometry.raster_kernels``): numba costs ~0.3 s to import and compiles each
loop on its first call, ~1 s, once per machine (``cache=True`` keeps the machine code beside
this file, or in the user's cache directory where this one is read-only).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def crop_bits(bits, x0, y0, inv, axis, x, y, c, s):  # pragma: no cover - compiled
    """Packed bits (n, n) uint8 of raster ``bits`` (h, w; cell (i, j) has its centre at
    (x0 + (j + 0.5) / inv, y0 + (i + 0.5) / inv)) at the ego-frame grid whose cells have ego x
    ``axis[row]`` and ego y ``axis[col]``, seen from pose (x, y) with heading cosine ``c`` and
    sine ``s``: nearest cell, truncated towards zero and clipped to the raster (whose border
    cells are empty)."""
    n = axis.shape[0]
    h, w = bits.shape
    out = np.empty((n, n), np.uint8)
    for r in range(n):
        ax = x + c * axis[r]
        ay = y + s * axis[r]
        for q in range(n):
            j = int(((ax - s * axis[q]) - x0) * inv)
            i = int(((ay + c * axis[q]) - y0) * inv)
            out[r, q] = bits[min(max(i, 0), h - 1), min(max(j, 0), w - 1)]
    return out


@numba.njit(cache=True, nogil=True)
def fill_boxes(out, corners, layer, half_extent, resolution):  # pragma: no cover - compiled
    """Set ``out[layer[k], row, col]`` (out: (L, n, n) bool) for every cell whose centre
    (x = half_extent - (row + 0.5) resolution, y = half_extent - (col + 0.5) resolution) lies
    left of (or on) all four edges of the counter-clockwise quadrilateral ``corners[k]`` (4, 2).
    Only the cells of each box's bounding box (widened by a cell) are tested."""
    n = out.shape[1]
    for k in range(corners.shape[0]):
        lo_x, hi_x = corners[k, :, 0].min(), corners[k, :, 0].max()
        lo_y, hi_y = corners[k, :, 1].min(), corners[k, :, 1].max()
        r0 = max(int(np.floor((half_extent - hi_x) / resolution)) - 1, 0)
        r1 = min(int(np.floor((half_extent - lo_x) / resolution)) + 1, n - 1)
        c0 = max(int(np.floor((half_extent - hi_y) / resolution)) - 1, 0)
        c1 = min(int(np.floor((half_extent - lo_y) / resolution)) + 1, n - 1)
        for row in range(r0, r1 + 1):
            cx = half_extent - (row + 0.5) * resolution
            for col in range(c0, c1 + 1):
                cy = half_extent - (col + 0.5) * resolution
                inside = True
                for e in range(4):
                    px, py = corners[k, e, 0], corners[k, e, 1]
                    f = (e + 1) % 4
                    ex, ey = corners[k, f, 0] - px, corners[k, f, 1] - py
                    if not ex * (cy - py) - ey * (cx - px) >= 0:
                        inside = False
                        break
                if inside:
                    out[layer[k], row, col] = True
