"""Log replay of V2X-Seq-SPD sequences, closed loop: the ego starts where and as fast as the
log's ego did and is then driven by the tracker (``kinematics.bicycle_step``); the other road
users come from the cooperative labels as tracks (``dair.tracks``), non-reactive or reactive
(``replay_agents``).

The road map is the sequence's HD map (the same RoadMap and cached rasters as open-loop
scoring), the route the map's lanes the logged ego drove through (``dair.replay``) and its
command that route's overall turn. The episode lasts the log plus one second (the time limit), and the context carries the
logged ego (``ScenarioContext.logged_ego``) for the log-replay policy and for the record's
comparison with the log. Scenario options: ``spd_root`` (required), ``agents`` and
``sequences`` (comma-separated ids to replay; all by default).

``PinnedReplay`` is the same sequence with the ego pinned to its log instead of driven: the
open-loop scorer runs policies through the closed loop on it, so observation building, plan
validation and the fallback are the closed loop's.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from map_sim.backends import BackendError
from map_sim.backends.replay_agents import ReplayAgents
from map_sim.backends.slots import AgentSlots
from map_sim.dair.reader import SpdReplays, read_spd
from map_sim.dair.replay import AGENT_CAPACITY, replay_sequence
from map_sim.dair.splits import sequence_splits
from map_sim.dair.tracks import Track, fitted_speed, sequence_tracks
from map_sim.kinematics import bicycle_step
from map_sim.observe.can_bus import turn_command
from map_sim.scenarios import ScenarioSpec
from map_sim.types import Agents, Control, EgoState, LoggedEgo, Route, ScenarioContext, WorldState
from map_sim.v2x.units import RoadsideSpec

TIME_MARGIN_S = 1.0  # past the log's end: time for an ego a little late to reach its route end


def logged_ego(sequence: str, worlds: list[WorldState]) -> LoggedEgo:
    """The ego of a replayed sequence's frames (``dair.replay.replay_sequence``) as a log, its
    speeds fitted over several frames (``fitted_speed``)."""
    times, xy = np.array([w.time for w in worlds]), np.array([w.ego.xy for w in worlds])
    return LoggedEgo(sequence, times, xy, np.unwrap([w.ego.heading for w in worlds]), fitted_speed(times, xy))


@lru_cache(maxsize=8)
def load_sequence(root: str, sequence: str, roadside: RoadsideSpec | None = None) -> tuple[ScenarioContext, LoggedEgo, tuple[Track, ...]]:
    """The replay context (with the sequence's roadside units, given ``roadside``), logged ego
    and tracks of one sequence (read once per process)."""
    replays = read_spd(Path(root), [sequence])
    context, worlds = replay_sequence(replays, sequence, roadside)
    return context, logged_ego(sequence, worlds), tuple(sequence_tracks(replays.frames[sequence]))


def split_sequences(spec: ScenarioSpec) -> dict[str, list[str]]:
    """``{split: sequence ids}`` of the spec's SPD root, of the ids in its ``sequences``
    option (comma-separated) where that is set."""
    root = spec.env_config.get("spd_root")
    if not root:
        raise ValueError(f"scenario {spec.id} replays an SPD root: give one (map-sim bench --spd ROOT)")
    only = [s for s in str(spec.env_config.get("sequences", "")).split(",") if s]
    return sequence_splits(Path(str(root)), only or None)


def sequence_for(spec: ScenarioSpec, seed: int) -> str:
    """The sequence episode ``seed`` replays: the k-th of its split's, for the split's k-th seed."""
    root = spec.env_config.get("spd_root")
    split = spec.split_of(seed)
    sequences = split_sequences(spec)[split.name]
    k = seed - split.first_seed
    if k >= len(sequences):
        have = f"seeds {split.first_seed}–{split.first_seed + len(sequences) - 1}" if sequences else "no seeds"
        raise ValueError(f"{root}: the {split.name} split has {len(sequences)} sequences ({have}); seed {seed} has none")
    return sequences[k]


class ReplayBackend:
    """A replayed sequence behind the Backend interface (see module docstring)."""

    pinned = False
    one_per_process = False

    def __init__(self) -> None:
        self._agents: ReplayAgents | None = None

    def reset(self, spec: ScenarioSpec, seed: int, sim_hz: float) -> tuple[ScenarioContext, WorldState]:
        sequence = sequence_for(spec, seed)
        replay, logged, tracks = load_sequence(str(Path(str(spec.env_config["spd_root"])).resolve()), sequence, spec.roadside)
        line = replay.route.centreline
        route = Route(replay.route.lane_ids, line, replay.route.s, turn_command(line))
        self._dt = 1.0 / sim_hz
        self._step = 0
        self._tracks = tracks
        self._agents = ReplayAgents(list(tracks), str(spec.env_config.get("agents", "log")))
        self._slots = AgentSlots(AGENT_CAPACITY)
        self._ego = EgoState(float(logged.xy[0, 0]), float(logged.xy[0, 1]), float(logged.heading[0]), float(logged.speed[0]))
        duration = float(logged.times[-1]) + TIME_MARGIN_S
        context = ScenarioContext(spec.id, int(seed), replay.road_map, route, self._dt, duration, logged, replay.roadside)
        return context, self._world()

    def _world(self) -> WorldState:
        t = self._step * self._dt
        self._poses = self._agents.poses(t)
        p = self._poses
        keep = np.argsort(np.hypot(*(p.xy - self._ego.xy).T))[:AGENT_CAPACITY] if len(p.index) else np.zeros(0, dtype=int)
        agents = Agents.empty(AGENT_CAPACITY)
        if len(keep):
            keys = [self._tracks[i].key for i in p.index[keep]]
            ids, slots = self._slots.place(keys)
            tracks = [self._tracks[i] for i in p.index[keep]]
            agents.ids[slots], agents.xy[slots] = ids, p.xy[keep]
            agents.heading[slots], agents.speed[slots] = p.heading[keep], p.speed[keep]
            agents.length[slots] = [tr.length for tr in tracks]
            agents.width[slots] = [tr.width for tr in tracks]
            agents.kind[slots] = [tr.kind for tr in tracks]
            agents.valid[slots] = True
        return WorldState(t, self._step, self._ego, agents)

    def step(self, control: Control) -> WorldState:
        if self._agents is None:
            raise RuntimeError("step() before reset()")
        self._agents.advance(self._poses, self._step * self._dt, self._dt, self._ego)
        self._ego = bicycle_step(self._ego, control, self._dt)
        self._step += 1
        return self._world()

    def close(self) -> None:
        self._agents = None


class PinnedReplay:
    """One read sequence with the ego pinned to its log, for open-loop scoring
    (``dair.score``): each step is the log's next frame as read (the ego at its logged pose,
    the agents at that frame's labels, the frame's own time), whatever the control, so a plan
    is scored and never driven. ``pinned`` tells the closed loop that no event of the log ends
    the episode; stepping past the last frame is a ``BackendError``."""

    pinned = True
    one_per_process = False

    def __init__(self, replays: SpdReplays, sequence: str) -> None:
        self._replays, self._sequence = replays, sequence
        self._worlds: list[WorldState] = []

    def reset(self, spec: ScenarioSpec, seed: int, sim_hz: float) -> tuple[ScenarioContext, WorldState]:
        context, self._worlds = replay_sequence(self._replays, self._sequence, spec.roadside)
        self._k = 0
        return replace(context, logged_ego=logged_ego(self._sequence, self._worlds)), self._worlds[0]

    def step(self, control: Control) -> WorldState:
        if self._k + 1 >= len(self._worlds):
            raise BackendError(f"sequence {self._sequence} has no frame after its last ({len(self._worlds) - 1})")
        self._k += 1
        return self._worlds[self._k]

    def close(self) -> None:
        self._worlds = []
