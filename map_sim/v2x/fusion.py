"""A received unit message moved into the ego frame at use time.

The unit's pose is the one it captured from (units are fixed); the ego pose is the ego's now.
Nothing is extrapolated: agents stand where they stood at capture, so a late message is as
stale in the ego frame as it was on air.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from map_sim.geometry import Grid, box_corners, rasterize_boxes, rotation, to_local, to_parent, wrap_angle
from map_sim.observe.map_mask import MAP_LAYERS
from map_sim.types import EgoState
from map_sim.v2x.payload import UnitMessage
from map_sim.v2x.units import RoadsideUnit


BOX_CHANNEL = "agents@-0.0s"  # where received boxes are drawn: the BEV's current agents
# The ego BEV channel each map layer of a ``map`` message adds to (crosswalks have none).
MAP_TO_BEV = {"drivable": "road_surface", "divider": "lane_markings", "boundary": "lane_markings"}


@dataclass(frozen=True)
class ReceivedMessage:
    """A unit's message as the ego uses it, in the ego frame at use time. ``raster`` (C, H, W)
    uint8 {0, 255} on the ego's grid, its layers named by ``channels``: the unit's BEV channels
    (``bev``; cells its raster does not cover are 0), the map layers (``map``), or the boxes'
    footprints in one ``agents@-0.0s`` layer (``boxes``, which also carry ``boxes`` (N, 7)
    float64 x, y, heading, length, width, vx, vy (m, rad, m/s) and ``ids`` (N,)). ``age_s``:
    use time minus capture time."""

    payload: str
    unit: str
    capture_s: float
    age_s: float
    raster: np.ndarray
    channels: tuple[str, ...]
    boxes: np.ndarray | None = None
    ids: np.ndarray | None = None


def fused_bev(observation) -> np.ndarray:
    """The observation's BEV (C, H, W) uint8 with every received message's layers added (a
    cell set in either is set) to the ego channel of the same meaning: the cooperative input
    of a planner trained on it. Without messages, the BEV itself."""
    if not observation.v2x:
        return observation.bev
    bev = observation.bev.copy()
    index = {name: k for k, name in enumerate(observation.channels)}
    for message in observation.v2x:
        for layer, name in zip(message.raster, message.channels):
            target = index.get(MAP_TO_BEV.get(name, name) if message.payload == "map" else name)
            if target is not None:
                np.maximum(bev[target], layer, out=bev[target])
    return bev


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


def to_ego(message: UnitMessage, unit: RoadsideUnit, ego: EgoState, now_s: float, grid: Grid,
           channels: tuple[str, ...]) -> ReceivedMessage:
    """``message`` from ``unit`` as the ego at pose ``ego`` uses it at ``now_s``; ``channels``
    names the layers of a ``bev`` message (the builder's)."""
    age = now_s - message.capture_s
    if message.payload == "boxes":
        boxes = boxes_to_ego(message.boxes, unit, ego)
        corners = box_corners(boxes[:, :2], boxes[:, 2], boxes[:, 3], boxes[:, 4])
        raster = rasterize_boxes(grid, corners)[None].view(np.uint8) * np.uint8(255)
        return ReceivedMessage("boxes", unit.id, message.capture_s, age, raster, (BOX_CHANNEL,), boxes, message.ids)
    raster = raster_to_ego(message.raster, grid, unit, ego) * np.uint8(255)
    names = channels if message.payload == "bev" else MAP_LAYERS
    return ReceivedMessage(message.payload, unit.id, message.capture_s, age, raster, tuple(names))
