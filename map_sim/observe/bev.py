"""Sensor-like BEV raster: agent boxes over a few frames and a degraded road surface.

Not ground truth: a perception model limits range, casts occlusion shadows behind vehicles,
drops blocks of road cells and jitters the pose the map is seen from, so a planner has to
infer the map (MAP's online-mapping module exists for exactly that).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from map_sim.geometry import Grid, rasterize_boxes, to_local
from map_sim.types import Agents, EgoState

BEARING_BINS = 1440  # 0.25° occlusion resolution


@dataclass(frozen=True)
class PerceptionConfig:
    """Degradation of the road-surface channels and agent visibility.

    range_m: nothing beyond this range is seen; occlusion: cells behind a vehicle (as seen
    from the ego) are hidden, and so are vehicles wholly behind others; dropout: probability a
    ``dropout_block_px`` square of road cells is lost; jitter_m / jitter_rad: std of the pose
    error the road surface is rendered with, and of agent box positions.
    """

    range_m: float = 50.0
    occlusion: bool = True
    dropout: float = 0.05
    dropout_block_px: int = 8
    jitter_m: float = 0.15
    jitter_rad: float = 0.005

    def __post_init__(self) -> None:
        for name in ("range_m", "dropout", "jitter_m", "jitter_rad"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"PerceptionConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.dropout > 1:
            raise ValueError(f"PerceptionConfig.dropout must be <= 1, got {self.dropout}")
        if self.dropout_block_px < 1:
            raise ValueError(f"PerceptionConfig.dropout_block_px must be >= 1, got {self.dropout_block_px}")


@lru_cache(maxsize=8)
def _bearing_bins(grid: Grid) -> np.ndarray:
    _, bearing = grid.polar
    return (((bearing + np.pi) / (2 * np.pi) * BEARING_BINS).astype(np.int64) % BEARING_BINS).astype(np.intp)


@lru_cache(maxsize=8)
def _within(grid: Grid, range_m: float) -> np.ndarray:
    """(H, W) bool, read-only: cells within ``range_m`` of the ego."""
    r, _ = grid.polar
    near = r <= range_m
    near.flags.writeable = False
    return near


def occlusion_ranges(corners_ego: np.ndarray) -> np.ndarray:
    """Nearest occluder range (BEARING_BINS,) m per bearing bin; inf where nothing occludes.

    corners_ego (N, 4, 2) boxes in the ego frame. Each box shadows the bearings its corners
    span, from its nearest corner outwards.
    """
    occ = np.full(BEARING_BINS, np.inf)
    if len(corners_ego) == 0:
        return occ
    bearing = np.arctan2(corners_ego[..., 1], corners_ego[..., 0])  # (N, 4)
    near = np.hypot(corners_ego[..., 0], corners_ego[..., 1]).min(1)  # (N,)
    centre = bearing[:, 0] + np.angle(np.exp(1j * (bearing - bearing[:, :1]))).mean(1)
    rel = np.angle(np.exp(1j * (bearing - centre[:, None])))  # spans never wrap relative to centre
    lo = np.floor((centre + rel.min(1) + np.pi) / (2 * np.pi) * BEARING_BINS).astype(np.int64)
    hi = np.floor((centre + rel.max(1) + np.pi) / (2 * np.pi) * BEARING_BINS).astype(np.int64)
    # Every box's bins lo..hi in one index array: box k's run starts where box k-1's ends.
    span = hi - lo + 1
    start = np.repeat(lo - np.cumsum(span) + span, span)
    idx = (np.arange(span.sum()) + start) % BEARING_BINS
    np.minimum.at(occ, idx, np.repeat(near, span))  # the nearest box wins a shared bin
    return occ


def visible_mask(grid: Grid, occ: np.ndarray, range_m: float) -> np.ndarray:
    """(H, W) bool: cells within range and not behind an occluder."""
    r, _ = grid.polar
    return _within(grid, range_m) & (r <= occ.take(_bearing_bins(grid)))


def visible_agents(corners_ego: np.ndarray, occ: np.ndarray, range_m: float) -> np.ndarray:
    """(N,) bool: an agent is seen if some corner is in range and not behind another agent."""
    r = np.hypot(corners_ego[..., 0], corners_ego[..., 1])  # (N, 4)
    b = np.arctan2(corners_ego[..., 1], corners_ego[..., 0])
    bins = ((b + np.pi) / (2 * np.pi) * BEARING_BINS).astype(np.int64) % BEARING_BINS
    return ((r <= range_m) & (r <= occ[bins] + 0.5)).any(1)


def dropout_mask(grid: Grid, p: float, block: int, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool: True where cells survive block dropout with probability 1 - p."""
    n = -(-grid.size // block)
    keep = rng.random((n, n)) >= p
    return np.repeat(np.repeat(keep, block, 0), block, 1)[: grid.size, : grid.size]


def agent_layers(
    grid: Grid,
    ego: EgoState,
    frames: list[Agents],
    seen: np.ndarray,
    jitter: np.ndarray,
) -> np.ndarray:
    """(F, H, W) bool: boxes of the agents in ``seen`` (A,) slots at each of ``frames``,
    drawn in the current ego frame with position noise ``jitter`` (A, 2) m."""
    corners, layer = [], []
    for f, agents in enumerate(frames):
        keep = agents.valid & seen
        corners.append(agents.corners()[keep] + jitter[keep, None, :])
        layer.append(np.full(int(keep.sum()), f))
    local = to_local(np.concatenate(corners), ego.xy, ego.heading)
    return rasterize_boxes(grid, local, np.concatenate(layer), len(frames))
