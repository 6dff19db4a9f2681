"""Traffic signals drawn as stop bars: a bar across the start of each signal-controlled
junction lane whose light says stop, for the BEV's optional ``signals`` channel and the rerun
recordings.

A light sits above the traffic, so a bar is seen within perception range whatever stands in
front of it (no occlusion), and drawn with the same pose error as the road surface.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from map_sim.geometry import box_corners
from map_sim.types import RoadMap

STOP_LIGHTS = frozenset("rRyYu")  # SUMO's red, amber and red-amber: do not enter
BAR_DEPTH_M = 1.0


def stop_bar_corners(road_map: RoadMap, lane_ids: Sequence[str]) -> np.ndarray:
    """(N, 4, 2) world m: for each of ``lane_ids`` (junction lanes of ``road_map``), a
    BAR_DEPTH_M-deep bar as wide as the lane, lying just before the lane's first point (on the
    stop line of the approach), across its direction of travel."""
    lanes = {lane.id: lane for lane in road_map.lanes}
    bars = []
    for lane_id in lane_ids:
        lane = lanes[lane_id]
        start, ahead = lane.centreline[0], lane.centreline[1] - lane.centreline[0]
        heading = float(np.arctan2(ahead[1], ahead[0]))
        centre = start - BAR_DEPTH_M / 2 * np.array([np.cos(heading), np.sin(heading)])
        bars.append(box_corners(centre, heading, BAR_DEPTH_M, lane.width))
    return np.array(bars).reshape(-1, 4, 2)


def stopped_lanes(signals: Sequence[tuple[str, str]]) -> list[str]:
    """The junction lanes of ``signals`` (WorldState.signals) whose light says stop."""
    return [lane for lane, light in signals if light in STOP_LIGHTS]
