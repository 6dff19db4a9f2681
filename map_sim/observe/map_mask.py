"""Clean map layers: rasterised once per map in the world frame, cropped per call.

The crop samples the cached world raster at the ego-rotated grid's cell centres (nearest
cell), so a call costs one gather over H × W cells however large the map is.
"""

from __future__ import annotations

import numpy as np
import shapely

from map_sim.geometry import Grid, WorldRaster, rasterize_world
from map_sim.types import RoadMap

MAP_LAYERS = ("drivable", "divider", "crosswalk", "boundary")
LINE_HALF_WIDTH_M = 0.3  # painted lines are ~0.15 m; widened so they survive the 0.5 m grid


def map_layer_geometries(road_map: RoadMap) -> dict[str, shapely.Geometry]:
    """The four mask layers as area geometries (lines buffered to a visible width)."""
    return {
        "drivable": road_map.drivable,
        "divider": road_map.dividers.buffer(LINE_HALF_WIDTH_M),
        "crosswalk": shapely.union_all(list(road_map.crosswalks)) if road_map.crosswalks else shapely.Polygon(),
        "boundary": road_map.boundary.buffer(LINE_HALF_WIDTH_M),
    }


_CACHE: dict[tuple[str, float], WorldRaster] = {}
MAX_CACHED_MAPS = 128


def world_raster(road_map: RoadMap, resolution: float) -> WorldRaster:
    """The map's packed layer raster, built on first use and cached by (map_id, resolution)."""
    key = (road_map.map_id, resolution)
    if key not in _CACHE:
        minx, miny, maxx, maxy = road_map.drivable.bounds
        bounds = (minx - 1.0, miny - 1.0, maxx + 1.0, maxy + 1.0)
        _CACHE[key] = rasterize_world(map_layer_geometries(road_map), bounds, resolution)
        # Maps differ per episode on the generated families and the replays, and a study runs
        # each row over the same maps in turn: hold a whole split's 100 maps (each raster is
        # ~0.2 MB; a replay map's dividers take seconds to buffer), bounded all the same.
        if len(_CACHE) > MAX_CACHED_MAPS:
            _CACHE.pop(next(iter(_CACHE)))
    return _CACHE[key]


def crop_bits(raster: WorldRaster, grid: Grid, x: float, y: float, heading: float) -> np.ndarray:
    """Packed layer bits (H, W) uint8 of the ego-centred grid at pose (x, y, heading), world:
    ``raster.sample_xy`` at every cell centre, in one compiled loop (``raster_kernels``).

    A cell's ego x is ``grid.axis[row]`` and its ego y ``grid.axis[col]``; its world point is
    x + c·ex − s·ey, y + s·ex + c·ey, summed left to right."""
    from map_sim import raster_kernels  # numba: imported on first use

    c, s = np.cos(heading), np.sin(heading)
    return raster_kernels.crop_bits(
        raster.bits, raster.x0, raster.y0, 1.0 / raster.resolution, grid.axis, float(x), float(y), float(c), float(s)
    )


def unpack(bits: np.ndarray, layers: range | list[int]) -> np.ndarray:
    """Selected layers (L, H, W) uint8 {0, 1} from packed bits (H, W)."""
    shifts = np.asarray(list(layers), dtype=np.uint8)[:, None, None]
    return (bits[None] >> shifts) & 1
