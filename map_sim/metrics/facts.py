"""Derived per-episode quantities shared by several metrics, each computed once on demand.

Everything here is a function of the EpisodeLog alone, so a saved log re-scores identically.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from scipy.signal import savgol_filter

from map_sim import events
from map_sim.geometry import box_corners, boxes_overlap, to_local, wrap_angle
from map_sim.types import EpisodeLog

STOPPED_SPEED = 0.05  # m/s, nuPlan's stopped threshold
BEHIND_HALF_ANGLE = np.radians(30)  # agent centre within ±30° of straight behind the ego
LANE_QUERY_M = 2.0  # lanes whose centreline is this close give the local flow and speed limit
SMOOTH_WINDOW_S = 0.7  # Savitzky-Golay window for comfort derivatives


@dataclass(frozen=True)
class Contact:
    """First contact with one agent: step index, agent slot, id and nuPlan collision type."""

    step: int
    slot: int
    agent_id: int
    kind: str  # stopped_ego | stopped_track | active_rear | active_front | active_lateral
    at_fault: bool


def agent_is_behind(ego_xy: np.ndarray, ego_heading: np.ndarray, agent_xy: np.ndarray) -> np.ndarray:
    """(...) bool: the agent's centre lies within ±30° of straight behind the ego."""
    rel = to_local(agent_xy, ego_xy, 0.0)
    bearing = wrap_angle(np.arctan2(rel[..., 1], rel[..., 0]) - ego_heading)
    return np.abs(bearing) >= np.pi - BEHIND_HALF_ANGLE


class EpisodeFacts:
    """Lazily computed views of one EpisodeLog (arrays over the T logged steps)."""

    def __init__(self, log: EpisodeLog) -> None:
        self.log = log

    @property
    def road_map(self):
        return self.log.context.road_map

    @cached_property
    def overlap(self) -> np.ndarray:
        """(T, A) bool: ego box overlaps agent slot a at step t."""
        a = self.log.agents
        return events.overlaps(self.log.ego_corners[:, None], a.corners(), a.valid)  # (T, 1, 4, 2) vs (T, A, 4, 2)

    @cached_property
    def contacts(self) -> list[Contact]:
        """The first contact with each agent id, classified as nuPlan does."""
        log, ov = self.log, self.overlap
        a, ego = log.agents, log.ego
        seen: set[int] = set()
        out = []
        for t, k in zip(*np.nonzero(ov)):
            agent_id = int(a.ids[t, k])
            if agent_id in seen:
                continue
            seen.add(agent_id)
            if ego[t, 3] < STOPPED_SPEED:
                kind = "stopped_ego"
            elif a.speed[t, k] < STOPPED_SPEED:
                kind = "stopped_track"
            elif agent_is_behind(ego[t, :2], ego[t, 2], a.xy[t, k]):
                kind = "active_rear"
            elif self._front_bumper_hits(t, k):
                kind = "active_front"
            else:
                kind = "active_lateral"
            at_fault = kind in ("stopped_track", "active_front") or (
                kind == "active_lateral" and not self._ego_in_one_lane(t)
            )
            out.append(Contact(int(t), int(k), agent_id, kind, at_fault))
        return out

    def _front_bumper_hits(self, t: int, k: int) -> bool:
        front = self.log.ego_corners[t, [0, 3]]  # front-left, front-right
        box = self.log.agents.corners()[t, k]
        return bool(shapely.intersects(shapely.LineString(front), shapely.Polygon(box)))

    def _ego_in_one_lane(self, t: int) -> bool:
        corners = self.log.ego_corners[t]
        return any(
            shapely.contains_xy(lane.polygon, corners[:, 0], corners[:, 1]).all() for lane in self.road_map.lanes
        )

    @cached_property
    def corner_offroad_m(self) -> np.ndarray:
        """(T, 4) distance (m) of each ego corner outside the drivable area (0 inside)."""
        return events.corner_offroad_m(self.road_map, self.log.ego_corners)

    @cached_property
    def progress_m(self) -> np.ndarray:
        """(T,) arc length (m) of the ego centre projected on the route."""
        return events.route_progress_m(self.log.context.route, self.log.ego[:, :2])

    @cached_property
    def lane_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(step, segment) pairs: lane centreline segments within LANE_QUERY_M of the ego."""
        pts = shapely.points(self.log.ego[:, :2])
        return self.road_map.segment_tree.query(pts, predicate="dwithin", distance=LANE_QUERY_M)

    @cached_property
    def kinematics(self) -> dict[str, np.ndarray]:
        """Smoothed ego derivatives (T,): accel_lon, accel_lat (m/s²), yaw_rate (rad/s),
        yaw_accel (rad/s²), jerk_lon and jerk (m/s³). Empty arrays for logs under 5 steps."""
        e, dt = self.log.ego, self.log.dt
        n = len(e)
        if n < 5:
            return {k: np.zeros(0) for k in ("accel_lon", "accel_lat", "yaw_rate", "yaw_accel", "jerk_lon", "jerk")}
        window = min(int(round(SMOOTH_WINDOW_S / dt)) | 1, n if n % 2 else n - 1)
        window = max(window, 5)

        def d(y: np.ndarray, k: int) -> np.ndarray:
            return savgol_filter(y, window, 3 if window > 5 else 2, deriv=k, delta=dt, axis=0, mode="interp")

        xy = e[:, :2]
        acc = d(xy, 2)  # (T, 2) world
        jerk = d(xy, 3) if window > 5 else np.gradient(acc, dt, axis=0)
        h = np.unwrap(e[:, 2])
        c, s = np.cos(h), np.sin(h)
        accel_lon = c * acc[:, 0] + s * acc[:, 1]
        accel_lat = -s * acc[:, 0] + c * acc[:, 1]
        return {
            "accel_lon": accel_lon,
            "accel_lat": accel_lat,
            "yaw_rate": d(h, 1),
            "yaw_accel": d(h, 2),
            "jerk_lon": d(accel_lon, 1),
            "jerk": np.linalg.norm(jerk, axis=1),
        }

    @cached_property
    def ttc_s(self) -> np.ndarray:
        """(T,) time to collision per step, capped at TTC_HORIZON_S (see time_to_collision)."""
        return time_to_collision(self.log)

    @cached_property
    def min_ttc_s(self) -> float:
        """Smallest time to collision over the episode, capped at TTC_HORIZON_S."""
        return float(self.ttc_s.min()) if len(self.ttc_s) else TTC_HORIZON_S


TTC_HORIZON_S = 3.0
TTC_STEP_S = 0.1


def time_to_collision(log: EpisodeLog) -> np.ndarray:
    """(T,) per step: the first time (0.1 s steps, <= 3 s) at which the ego box, projected at
    constant velocity, overlaps an agent box projected likewise; TTC_HORIZON_S where none.
    Steps with the ego stopped, agents already in contact and agents behind the ego are
    excluded."""
    e, a = log.ego, log.agents
    out = np.full(len(e), TTC_HORIZON_S)
    moving = e[:, 3] >= STOPPED_SPEED
    reach = TTC_HORIZON_S * (e[:, 3:4] + a.speed) + 10.0  # (T, A) m: farther agents cannot meet
    near = np.linalg.norm(a.xy - e[:, None, :2], axis=-1) <= reach
    candidate = a.valid & moving[:, None] & near
    candidate &= ~boxes_overlap(log.ego_corners[:, None], a.corners())
    candidate &= ~agent_is_behind(e[:, None, :2], e[:, None, 2], a.xy)
    t_idx, k_idx = np.nonzero(candidate)
    if len(t_idx) == 0:
        return out
    taus = np.arange(1, int(round(TTC_HORIZON_S / TTC_STEP_S)) + 1) * TTC_STEP_S  # (H,)
    ev = e[t_idx, 3:4] * np.stack([np.cos(e[t_idx, 2]), np.sin(e[t_idx, 2])], -1)  # (P, 2)
    ego_xy = e[t_idx, None, :2] + taus[None, :, None] * ev[:, None]  # (P, H, 2)
    ego_box = box_corners(ego_xy, e[t_idx, 2, None], e[t_idx, 4, None], e[t_idx, 5, None])
    av = a.speed[t_idx, k_idx, None] * np.stack([np.cos(a.heading[t_idx, k_idx]), np.sin(a.heading[t_idx, k_idx])], -1)
    ag_xy = a.xy[t_idx, k_idx, None] + taus[None, :, None] * av[:, None]
    ag_box = box_corners(
        ag_xy, a.heading[t_idx, k_idx, None], a.length[t_idx, k_idx, None], a.width[t_idx, k_idx, None]
    )
    hit = boxes_overlap(ego_box, ag_box)  # (P, H)
    first = np.where(hit.any(1), taus[np.argmax(hit, axis=1)], TTC_HORIZON_S)
    np.minimum.at(out, t_idx, first)
    return out
