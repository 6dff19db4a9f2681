"""The road users of an SPD sequence as tracks: each labelled object's world poses over time,
joined by its track id, and where each one is at any simulator time.

A track is interpolated between its labelled frames (linearly in position, along the shorter
way round in heading) and holds no position outside them: before its first label and after
its last it is out of view, as it is across a gap longer than ``GAP_S`` (a dropped frame is
0.2 s; longer gaps mean it left the labelled area and came back).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from map_sim.dair.reader import Frame, transform_points
from map_sim.geometry import wrap_angle
from map_sim.types import AGENT_PEDESTRIAN, AGENT_VEHICLE

GAP_S = 0.35
SPEED_FIT_S = 0.5  # a speed is fitted over the samples this close in time
PEDESTRIAN_TYPES = frozenset({"Pedestrian"})  # every other labelled type moves like a vehicle


@dataclass(frozen=True, eq=False)
class Track:
    """One labelled object: its track ``key``, class (AGENT_*), box size (m, the median of its
    labels) and samples: times (N,) s from the sequence start, xy (N, 2) m world, heading (N,)
    rad unwrapped (so interpolation never spins), speed (N,) m/s fitted to the displacements."""

    key: str
    kind: int
    length: float
    width: float
    times: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray

    def state_at(self, t: float) -> tuple[np.ndarray, float, float] | None:
        """(xy (2,), heading, speed) at ``t`` s, or None where the track is out of view."""
        times = self.times
        if t < times[0] - 1e-9 or t > times[-1] + 1e-9:
            return None
        k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1))
        if k == len(times) - 1:
            return self.xy[k].copy(), float(wrap_angle(self.heading[k])), float(self.speed[k])
        if times[k + 1] - times[k] > GAP_S:
            return None
        w = (t - times[k]) / (times[k + 1] - times[k])
        xy = self.xy[k] + w * (self.xy[k + 1] - self.xy[k])
        heading = self.heading[k] + w * (self.heading[k + 1] - self.heading[k])
        return xy, float(wrap_angle(heading)), float(self.speed[k] + w * (self.speed[k + 1] - self.speed[k]))


def fitted_speed(times: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Speed (T,) m/s at each of ``times`` (T,) s (increasing) along positions ``xy`` (T, 2) m: the
    slope of a quadratic fitted to distance travelled over a 2·SPEED_FIT_S window about each
    sample, shifted to lie inside the samples at their ends.

    One sample's displacement over one stamp difference is off by up to 20 % where stamps
    jitter (by ±15 ms in an export): a replayed ego started from such a speed was off its log
    by half a metre within its first plan, and reactive agents took their start from it. The
    window is shifted rather than cut at the ends: a quadratic's slope at the edge of half a
    window is off by metres per second. A track's samples are its labels and may have gaps;
    a lone sample stands."""
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    speed = np.zeros(len(times))
    if len(times) < 2:
        return speed
    for k, t in enumerate(times):
        lo = float(np.clip(t - SPEED_FIT_S, times[0], max(times[-1] - 2 * SPEED_FIT_S, times[0])))
        near = (times >= lo - 1e-9) & (times <= lo + 2 * SPEED_FIT_S + 1e-9)
        degree = min(2, int(near.sum()) - 1)
        if degree >= 1:  # else a label alone in its window (between gaps): it stands
            speed[k] = max(float(np.polyfit(times[near] - t, travelled[near], degree)[-2]), 0.0)
    return speed


def sequence_tracks(frames: list[Frame]) -> list[Track]:
    """Tracks (ordered by first appearance) of a sequence's frames (sorted by time); an
    object's samples are its labels, in world coordinates, at the frames' times."""
    t0 = frames[0].timestamp
    samples: dict[str, list] = {}
    types: dict[str, str] = {}
    for f in frames:
        for b in f.boxes:
            xy = transform_points(f.world_lidar, np.array([b.x, b.y]))
            samples.setdefault(b.track_id, []).append((f.timestamp - t0, xy, b.yaw + f.yaw, b.length, b.width))
            types.setdefault(b.track_id, b.type)
    tracks = []
    for key, rows in samples.items():
        times = np.array([r[0] for r in rows])
        xy = np.array([r[1] for r in rows])
        heading = np.unwrap(np.array([r[2] for r in rows]))
        speed = fitted_speed(times, xy)
        kind = AGENT_PEDESTRIAN if types[key] in PEDESTRIAN_TYPES else AGENT_VEHICLE
        length = float(np.median([r[3] for r in rows]))
        width = float(np.median([r[4] for r in rows]))
        tracks.append(Track(key, kind, length, width, times, xy, heading, speed))
    return tracks
