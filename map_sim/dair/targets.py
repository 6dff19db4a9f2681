"""Planning ground truth of SPD samples: waypoints with masks, commands, ego status, and the
occupancy and drivable rasters the open-loop scorer tests against (computed once)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from map_sim.dair.reader import VEHICLE_TYPES_SET, SpdReplays, transform_points
from map_sim.metrics.open_loop import (
    DRIVABLE_RES,
    OCC_RES,
    OCC_SIZE,
    OpenLoopTargets,
    rasterize_polygons_index,
    rasterize_quad_layers,
)
from map_sim.geometry import box_corners
from map_sim.observe.can_bus import can_bus_from_poses
from map_sim.types import COMMAND_FORWARD, COMMAND_LEFT, COMMAND_RIGHT, PLAN_DT, PLAN_STEPS, CanBus

MAP_QUERY_RADIUS_M = 90.0  # map polygons farther than this from the ego cannot reach the 51 m patch


def command_from(waypoints: np.ndarray, mask: np.ndarray) -> int:
    """From the last valid waypoint: y <= -2 right, y >= 2 left, else (or none) forward."""
    valid = np.flatnonzero(mask)
    if len(valid) == 0:
        return COMMAND_FORWARD
    y = waypoints[valid[-1], 1]
    return COMMAND_RIGHT if y <= -2 else COMMAND_LEFT if y >= 2 else COMMAND_FORWARD


@dataclass(frozen=True)
class SampleInfo:
    """One 2 Hz sample: its token (vehicle frame id), sequence, time, ego status, command."""

    token: str
    sequence: str
    timestamp: float
    can_bus: CanBus


def planning_targets(
    replays: SpdReplays, ego_dt: str = "actual", on_sample: Callable[[int, int], None] | None = None
) -> tuple[list[SampleInfo], OpenLoopTargets]:
    """Samples and their targets, in sequence order, then time order within a sequence.

    ego_dt: "actual" differences poses over the true interval between samples, "fixed" over
    the nominal 0.5 s (the MAP paper reports both). ``on_sample(done, total)`` is called after
    each sample (a progress bar).
    """
    if ego_dt not in ("actual", "fixed"):
        raise ValueError(f"--ego-dt must be actual or fixed, got {ego_dt!r}")
    infos, gts, masks, occs, drivs = [], [], [], [], []
    total = sum(len(idx) for idx in replays.samples.values())
    for seq in sorted(replays.samples):
        frames, idx = replays.frames[seq], replays.samples[seq]
        cars = [_vehicle_corners(frames[i]) for i in idx]  # each sample frame's, in its own LiDAR frame
        for n, i in enumerate(idx):
            f = frames[i]
            inv = np.linalg.inv(f.world_lidar)
            gt = np.zeros((PLAN_STEPS, 2))
            mask = np.zeros(PLAN_STEPS)
            steps = min(PLAN_STEPS, len(idx) - 1 - n)  # future samples the sequence still has
            quads, layer = [], []
            for k in range(1, steps + 1):
                rel = inv @ frames[idx[n + k]].world_lidar  # future LiDAR pose in LiDAR(s)
                gt[k - 1], mask[k - 1] = rel[:2, 3], 1.0
                quads.append(transform_points(rel, cars[n + k]))
                layer.append(np.full(len(cars[n + k]), k - 1))
            occ = np.ones((PLAN_STEPS, OCC_SIZE, OCC_SIZE), dtype=bool)  # no future: all occupied
            if steps:
                occ[:steps] = rasterize_quad_layers(
                    np.concatenate(quads), np.concatenate(layer), steps, OCC_SIZE * OCC_RES / 2, OCC_RES, OCC_SIZE
                )
            past = [frames[j] for j in idx[max(0, n - 2) : n + 1]]
            poses = np.array([(p.world_lidar[0, 3], p.world_lidar[1, 3], p.yaw) for p in past])
            times = np.array([p.timestamp for p in past])
            can = can_bus_from_poses(
                times, poses, reported_speed=0.0, command=command_from(gt, mask),
                fixed_dt=PLAN_DT if ego_dt == "fixed" else None,
            )
            infos.append(SampleInfo(f.frame_id, seq, f.timestamp, can))
            gts.append(gt)
            masks.append(mask)
            occs.append(occ)
            drivs.append(drivable_raster(replays, f))
            if on_sample:
                on_sample(len(infos), total)
    return infos, OpenLoopTargets(np.array(gts), np.array(masks), np.array(occs), np.array(drivs))


def _vehicle_corners(frame) -> np.ndarray:
    """(M, 4, 2) corners of the frame's vehicle-class label boxes, in its LiDAR frame."""
    cars = np.array([(b.x, b.y, b.yaw, b.length, b.width) for b in frame.boxes if b.type in VEHICLE_TYPES_SET]).reshape(-1, 5)
    return box_corners(cars[:, :2], cars[:, 2], cars[:, 3], cars[:, 4]).reshape(-1, 4, 2)


def drivable_raster(replays: SpdReplays, frame) -> np.ndarray:
    """(200, 200) [row = y, col = x] union of lane, junction and crosswalk polygons in the
    frame's LiDAR frame: a 102.4 m patch at 0.512 m/px, cell = round((p + 51.2) / 0.512)."""
    hd = replays.maps.get(frame.map_name)
    if hd is None:
        return np.zeros((OCC_SIZE, OCC_SIZE), dtype=bool)
    inv = np.linalg.inv(frame.world_lidar)
    ego = frame.world_lidar[:2, 3]
    near = [p for p in hd.drivable_polygons if np.min(np.abs(p - ego).max(1)) < MAP_QUERY_RADIUS_M or _surrounds(p, ego)]
    polys = [transform_points(inv, p) for p in near]
    return rasterize_polygons_index(polys, OCC_SIZE * DRIVABLE_RES / 2, DRIVABLE_RES, OCC_SIZE)


def _surrounds(poly: np.ndarray, point: np.ndarray) -> bool:
    lo, hi = poly.min(0), poly.max(0)
    return bool((lo <= point).all() and (point <= hi).all())
