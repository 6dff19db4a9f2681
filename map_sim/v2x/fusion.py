"""A received unit message moved into the ego frame at use time.

The unit's pose is the one it captured from (units are fixed); the ego pose is the ego's now.
Nothing is extrapolated: agents stand where they stood at capture, so a late message is as
stale in the ego frame as it was on air.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from map_sim.geometry import Grid, rotation, to_local, to_parent, wrap_angle
from map_sim.types import EgoState
from map_sim.v2x.payload import UnitMessage
from map_sim.v2x.units import RoadsideUnit


@dataclass(frozen=True)
class ReceivedMessage:
    """A unit's message as the ego uses it, in the ego frame at use time: ``raster`` (C, H, W)
    uint8 {0, 255} on the ego's grid (``bev``, ``map``; cells the unit's raster does not cover
    are 0) or ``boxes`` (N, 7) float64 x, y, heading, length, width, vx, vy (m, rad, m/s) with
    ``ids`` (N,) (``boxes``). ``age_s``: use time minus capture time."""

    payload: str
    unit: str
    capture_s: float
    age_s: float
    raster: np.ndarray | None = None
    boxes: np.ndarray | None = None
    ids: np.ndarray | None = None


def boxes_to_ego(boxes: np.ndarray, unit: RoadsideUnit, ego: EgoState) -> np.ndarray:
    """(N, 7) boxes in the unit's frame -> the same boxes in the ego frame."""
    world = to_parent(boxes[:, :2].astype(float), unit.xy, unit.heading)
    out = boxes.astype(float).copy()
    out[:, :2] = to_local(world, ego.xy, ego.heading)
    out[:, 2] = wrap_angle(boxes[:, 2] + unit.heading - ego.heading)
    out[:, 5:7] = boxes[:, 5:7] @ rotation(unit.heading - ego.heading).T
    return out


def raster_to_ego(raster: np.ndarray, grid: Grid, unit: RoadsideUnit, ego: EgoState) -> np.ndarray:
    """(C, H, W) raster on the unit's grid -> (C, H, W) on the ego's, nearest cell; cells of
    the ego grid outside the unit's are 0."""
    x, y = grid.cell_centres
    world = to_parent(np.stack([x, y], axis=-1), ego.xy, ego.heading)  # (H, W, 2)
    row, col, inside = grid.index(to_local(world, unit.xy, unit.heading))
    out = np.zeros_like(raster)
    out[:, inside] = raster[:, row[inside], col[inside]]
    return out


def to_ego(message: UnitMessage, unit: RoadsideUnit, ego: EgoState, now_s: float, grid: Grid) -> ReceivedMessage:
    """``message`` from ``unit`` as the ego at pose ``ego`` uses it at ``now_s``."""
    age = now_s - message.capture_s
    if message.payload == "boxes":
        return ReceivedMessage("boxes", unit.id, message.capture_s, age, boxes=boxes_to_ego(message.boxes, unit, ego),
                               ids=message.ids)
    raster = raster_to_ego(message.raster, grid, unit, ego) * np.uint8(255)
    return ReceivedMessage(message.payload, unit.id, message.capture_s, age, raster=raster)
