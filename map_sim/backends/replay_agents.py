"""The other road users of a replayed log: non-reactive (every one on its logged track) or
reactive (on its logged track until the ego, or an agent already off its log, is in its way;
from then on an IDM controller along its logged path keeps it from driving into them).

Reactive agents follow Waymax's IDM agents: the path is the one the log drove, only the
speed along it is the controller's. An agent leaves its log when IDM would brake harder than
the log did (by more than ``DIVERGE_MPS2``) and never returns to it: it is late from then on,
and it leaves the scene at the end of its path. Who leads whom is judged in the follower's
path (its last segment run on straight), up to ``LOOKAHEAD_M`` ahead along it and within the
two boxes' half widths of it:
a leader is an agent off its log or the ego, never a logged agent (the logged ones are already
consistent with each other, and IDM's spacing is not every logged driver's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from map_sim.dair.tracks import Track
from map_sim.geometry import interpolate_polyline, polyline_arclength, polyline_heading, project_to_polyline
from map_sim.types import AGENT_PEDESTRIAN, EgoState

AGENT_MODES = ("log", "reactive")
LOOKAHEAD_M = 30.0
LATERAL_MARGIN_M = 0.3
DIVERGE_MPS2 = 0.5
STATIC_PATH_M = 0.5  # a track that moves less than this over the log stands where it was labelled


@dataclass(frozen=True)
class IdmConfig:
    """Intelligent Driver Model: accel_max, brake_comfort, brake_max m/s², headway_s s, gap_min
    m (pedestrians keep ``gap_min_pedestrian``), delta the free-road exponent."""

    accel_max: float = 2.0
    brake_comfort: float = 3.0
    brake_max: float = 8.0
    headway_s: float = 1.0
    gap_min: float = 2.0
    gap_min_pedestrian: float = 1.0
    delta: float = 4.0


def idm_accel(v: np.ndarray, v0: np.ndarray, gap: np.ndarray, v_lead: np.ndarray, s_min: np.ndarray, cfg: IdmConfig) -> np.ndarray:
    """(A,) IDM acceleration m/s² at speed v towards desired speed v0, ``gap`` m behind a leader
    at ``v_lead`` (gap inf: free road), clipped to [-brake_max, accel_max]."""
    free = 1.0 - (np.maximum(v, 0.0) / np.maximum(v0, 0.1)) ** cfg.delta
    desired = s_min + np.maximum(v * cfg.headway_s + v * (v - v_lead) / (2 * np.sqrt(cfg.accel_max * cfg.brake_comfort)), 0.0)
    interaction = np.where(np.isfinite(gap), (desired / np.maximum(gap, 0.1)) ** 2, 0.0)
    return np.clip(cfg.accel_max * (free - interaction), -cfg.brake_max, cfg.accel_max)


@dataclass(frozen=True)
class AgentPoses:
    """Where the agents in view are: track indices (N,), xy (N, 2), heading (N,), speed (N,)."""

    index: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    speed: np.ndarray


class ReplayAgents:
    """The agents of one replayed sequence, in ``mode`` "log" or "reactive" (see module)."""

    def __init__(self, tracks: list[Track], mode: str, config: IdmConfig = IdmConfig()) -> None:
        if mode not in AGENT_MODES:
            raise ValueError(f"agents must be one of {', '.join(AGENT_MODES)}, got {mode!r}")
        self.tracks, self.mode, self.config = tracks, mode, config
        self.paths = [t.xy for t in tracks]
        self.arcs = [polyline_arclength(t.xy) for t in tracks]
        self.lengths = np.array([t.length for t in tracks])
        self.widths = np.array([t.width for t in tracks])
        n = len(tracks)
        self.diverged = np.zeros(n, dtype=bool)
        self.s = np.zeros(n)  # arc length along the logged path, for agents off their log
        self.v = np.zeros(n)
        self.v0 = np.array([max(float(t.speed.max()), 1.0) for t in tracks]) if n else np.zeros(0)
        self.s_min = np.array([config.gap_min_pedestrian if t.kind == AGENT_PEDESTRIAN else config.gap_min for t in tracks])
        self.moving = np.array([a[-1] >= STATIC_PATH_M for a in self.arcs], dtype=bool)
        self.gone = np.zeros(n, dtype=bool)

    def _logged(self, t: float) -> tuple[list[int], list]:
        index, states = [], []
        for k, track in enumerate(self.tracks):
            state = track.state_at(t)
            if state is not None:
                index.append(k)
                states.append(state)
        return index, states

    def poses(self, t: float) -> AgentPoses:
        """The agents in view at ``t`` s (logged ones from their tracks, the others where their
        controller has brought them)."""
        index, states = self._logged(t)
        rows = {k: s for k, s in zip(index, states) if not self.diverged[k]}
        for k in np.flatnonzero(self.diverged & ~self.gone):
            xy = interpolate_polyline(self.paths[k], self.arcs[k], np.array([self.s[k]]))[0]
            heading = float(polyline_heading(self.paths[k], self.arcs[k], np.array([self.s[k]]))[0])
            rows[int(k)] = (xy, heading, float(self.v[k]))
        keys = sorted(rows)
        if not keys:
            return AgentPoses(np.zeros(0, dtype=int), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
        return AgentPoses(
            np.array(keys), np.array([rows[k][0] for k in keys]), np.array([rows[k][1] for k in keys]),
            np.array([rows[k][2] for k in keys]),
        )

    def advance(self, now: AgentPoses, t: float, dt: float, ego: EgoState) -> None:
        """Move the reactive agents from ``now`` (their poses at ``t``) to ``t + dt`` given the
        ego at ``t``; logged agents need nothing (their tracks say where they are)."""
        if self.mode == "log" or len(now.index) == 0:
            return
        cfg = self.config
        k = now.index
        # Leaders: the ego and every agent already off its log.
        lead_xy = np.concatenate([ego.xy[None], now.xy[self.diverged[k]]])
        lead_len = np.concatenate([[ego.length], self.lengths[k[self.diverged[k]]]])
        lead_wid = np.concatenate([[ego.width], self.widths[k[self.diverged[k]]]])
        lead_v = np.concatenate([[ego.speed], now.speed[self.diverged[k]]])
        own_len, own_wid = self.lengths[k], self.widths[k]
        gap = np.full((len(k), len(lead_xy)), np.inf)
        # A leader within LOOKAHEAD_M along a path and within half widths of it is at most
        # that far (plus the half widths) in a straight line: only those followers project.
        reach = LOOKAHEAD_M + (own_wid[:, None] + lead_wid[None]) / 2 + LATERAL_MARGIN_M
        near = (np.linalg.norm(lead_xy[None] - now.xy[:, None], axis=-1) < reach).any(1)
        for n, j in enumerate(k):
            if not (self.moving[j] and near[n]):
                continue
            # Along the follower's own path, which may bend: a leader on it round a corner is
            # not straight ahead (judged on a straight line, a follower turning behind the ego
            # never saw it, and drove into it at its free speed).
            s_own = project_to_polyline(now.xy[n][None], self.paths[j], self.arcs[j])[0][0]
            s_lead, lateral = project_to_polyline(lead_xy, self.paths[j], self.arcs[j])
            ahead = s_lead - s_own
            in_way = (ahead > 0) & (ahead < LOOKAHEAD_M) & (np.abs(lateral) < (own_wid[n] + lead_wid) / 2 + LATERAL_MARGIN_M)
            in_way &= (np.abs(lead_xy - now.xy[n]) > 1e-6).any(-1)  # an agent does not lead itself
            gap[n] = np.where(in_way, ahead - (own_len[n] + lead_len) / 2, np.inf)
        nearest = np.argmin(gap, axis=1)
        rows = np.arange(len(k))
        g, vl = gap[rows, nearest], lead_v[nearest]
        a = idm_accel(now.speed, self.v0[k], g, vl, self.s_min[k], cfg)

        logged_next = {j: st for j, st in zip(*self._logged(t + dt))}
        for n, j in enumerate(k):
            if not self.moving[j]:
                continue
            if not self.diverged[j]:
                nxt = logged_next.get(int(j))
                log_accel = (nxt[2] - now.speed[n]) / dt if nxt is not None else 0.0
                if not (np.isfinite(g[n]) and a[n] < log_accel - DIVERGE_MPS2):
                    continue
                self.diverged[j] = True
                self.s[j] = float(project_to_polyline(now.xy[n][None], self.paths[j], self.arcs[j])[0][0])
                self.v[j] = float(now.speed[n])
            v = max(self.v[j] + a[n] * dt, 0.0)
            self.s[j] += (self.v[j] + v) / 2 * dt
            self.v[j] = v
            if self.s[j] >= self.arcs[j][-1]:
                self.gone[j] = True

