"""Builds the Observation a policy sees from the recent world states of an episode."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from map_sim.geometry import Grid, rasterize_boxes, to_local
from map_sim.observe.bev import (
    BEARING_BINS,
    PerceptionConfig,
    agent_layers,
    dropout_mask,
    occlusion_ranges,
    visible_agents,
    visible_mask,
)
from map_sim.observe.can_bus import can_bus_from_poses, route_command
from map_sim.observe.ego_status_noise import EgoStatusChannel, EgoStatusPerturbation
from map_sim.observe.map_mask import MAP_LAYERS, crop_bits, unpack, world_raster
from map_sim.observe.signals import stop_bar_corners, stopped_lanes
from map_sim.types import Agents, EgoState, Observation, Privileged, ScenarioContext, WorldState
from map_sim.v2x.link import V2XConfig, V2XLink
from map_sim.v2x.units import roadside_units

CAN_DT_MODES = ("actual", "fixed")


@dataclass(frozen=True)
class ObservationConfig:
    """Grid, BEV layers and CAN-bus convention.

    agent_history_s: ages (s) of the agent frames drawn, newest first; can_bus_dt: "actual"
    differences poses over their real intervals, "fixed" over the nominal simulator step;
    signals: add a last channel, ``signals``, with a stop bar where a junction lane's light is
    red or amber (``observe.signals``; empty on backends without signals). Off by default: the
    shipped checkpoints were trained without it, and the other channels are the same either way.
    ego_status: how the CAN bus reaching the planner is corrupted (``observe.ego_status_noise``;
    none by default). v2x: what the scenario's roadside units send the ego and over what link
    (``map_sim.v2x``; nothing by default: the observation is then exactly as without it).
    """

    grid: Grid = field(default_factory=Grid)
    agent_history_s: tuple[float, ...] = (0.0, 0.5, 1.0)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    can_bus_dt: str = "actual"
    signals: bool = False
    ego_status: EgoStatusPerturbation = field(default_factory=EgoStatusPerturbation)
    v2x: V2XConfig = field(default_factory=V2XConfig)

    def __post_init__(self) -> None:
        if self.can_bus_dt not in CAN_DT_MODES:
            raise ValueError(f"can_bus_dt must be one of {CAN_DT_MODES}, got {self.can_bus_dt!r}")
        if not self.agent_history_s or any(a < 0 for a in self.agent_history_s):
            raise ValueError(f"agent_history_s must be non-empty ages >= 0, got {self.agent_history_s}")

    @property
    def channels(self) -> tuple[str, ...]:
        signals = ("signals",) if self.signals else ()
        return tuple(f"agents@-{a:.1f}s" for a in self.agent_history_s) + ("road_surface", "lane_markings") + signals


class ObservationBuilder:
    """Per-episode builder: ``reset`` once, then ``build`` at each planner call.

    Holds only what is fixed for the episode (the cached map raster) and the perception noise
    generator; everything else comes from the world-state history it is given.
    """

    def __init__(self, config: ObservationConfig | None = None) -> None:
        self.config = config or ObservationConfig()
        self._context: ScenarioContext | None = None
        self._rng = np.random.default_rng(0)
        self._bars: dict[str, np.ndarray] = {}
        self._ego_status = EgoStatusChannel(self.config.ego_status, 0)
        self.link = V2XLink(self.config.v2x, self) if self.config.v2x.active else None

    def reset(self, context: ScenarioContext) -> None:
        self._context = context
        # The episode map's packed layer raster (cached per map).
        self.raster = world_raster(context.road_map, self.config.grid.resolution)
        self._rng = np.random.default_rng([context.seed, 0xBE5])
        self._ego_status = EgoStatusChannel(self.config.ego_status, context.seed)
        # Stop bars of every lane (world frame), once per episode: a light only switches them.
        ids = [lane.id for lane in context.road_map.lanes] if self.config.signals else []
        self._bars = dict(zip(ids, stop_bar_corners(context.road_map, ids)))
        if self.link is not None:
            self.link.reset(context, roadside_units(context))

    def build(self, history: Sequence[WorldState], privileged: bool = False) -> Observation:
        """Observation at ``history[-1]``; history is the episode's world states, oldest first."""
        if self._context is None:
            raise RuntimeError("build() before reset()")
        cfg, ctx = self.config, self._context
        world = history[-1]
        frames = [history[-1 - back].agents for back in self.history_steps(len(history))]
        bev, _, _ = self.render(world.ego, world.agents, frames, world.signals, self._rng)

        recent = history[-3:]
        ego = world.ego
        can_bus = can_bus_from_poses(
            np.array([w.time for w in recent]),
            np.array([(w.ego.x, w.ego.y, w.ego.heading) for w in recent]),
            reported_speed=ego.speed,
            command=route_command(ctx.route, ego.x, ego.y, ego.heading, ego.speed),
            fixed_dt=ctx.sim_dt if cfg.can_bus_dt == "fixed" else None,
        )
        can_bus = self._ego_status(can_bus)
        priv = None
        if privileged:
            priv = Privileged(world, ctx, self.map_masks(world))
        v2x = self.link.receive(history) if self.link is not None else ()
        return Observation(world.time, bev, cfg.channels, can_bus, priv, v2x)

    def history_steps(self, available: int) -> list[int]:
        """How many frames back each of ``agent_history_s`` lies, within the ``available`` ones."""
        dt = self._context.sim_dt
        return [min(int(round(age / dt)), available - 1) for age in self.config.agent_history_s]

    def _visibility(self, viewpoint: EgoState, agents: Agents, range_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Which slots of ``agents`` are seen from ``viewpoint`` (A,) bool, and the nearest
        occluder's range per bearing (BEARING_BINS,) m."""
        corners = to_local(agents.corners(), viewpoint.xy, viewpoint.heading)[agents.valid]  # (N, 4, 2)
        occ = occlusion_ranges(corners) if self.config.perception.occlusion else np.full(BEARING_BINS, np.inf)
        seen = np.zeros(agents.capacity, dtype=bool)
        seen[agents.valid] = visible_agents(corners, occ, range_m)
        return seen, occ

    def seen_agents(self, viewpoint: EgoState, agents: Agents, range_m: float | None = None) -> np.ndarray:
        """(A,) bool: the slots of ``agents`` seen from ``viewpoint`` (range and occlusion)."""
        return self._visibility(viewpoint, agents, self.config.perception.range_m if range_m is None else range_m)[0]

    def render(self, viewpoint: EgoState, agents: Agents, frames: list[Agents], signals, rng: np.random.Generator,
               range_m: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The BEV raster (C, H, W) uint8 seen from ``viewpoint`` (a pose: the ego's, or a
        roadside unit's) in its frame, with this builder's perception model out to ``range_m``
        (default the perception config's): ``agents`` now (their occlusion and range decide
        which are seen), ``frames`` the agents at each of ``agent_history_s``, ``signals`` the
        world's lights, noise drawn from ``rng``. Also which slots of ``agents`` were seen (A,)
        and the position noise they were drawn with (A, 2) m."""
        cfg, grid, per = self.config, self.config.grid, self.config.perception
        range_m = per.range_m if range_m is None else range_m
        seen, occ = self._visibility(viewpoint, agents, range_m)
        jitter = rng.normal(0.0, per.jitter_m, (agents.capacity, 2))
        agent_bev = agent_layers(grid, viewpoint, frames, seen, jitter)

        dx, dy = rng.normal(0.0, per.jitter_m, 2)
        dh = rng.normal(0.0, per.jitter_rad)
        seen_bits = crop_bits(self.raster, grid, viewpoint.x + dx, viewpoint.y + dy, viewpoint.heading + dh)
        # Drivable (bit 0) and paint: a divider (bit 1) or the road edge (bit 3).
        seen_map = np.stack([seen_bits & 0b0001, seen_bits & 0b1010]) != 0
        keep = visible_mask(grid, occ, range_m)
        if per.dropout > 0:
            keep &= dropout_mask(grid, per.dropout, per.dropout_block_px, rng)
        seen_map &= keep[None]

        layers = [agent_bev, seen_map]
        if cfg.signals:
            bars = np.array([self._bars[lane] for lane in stopped_lanes(signals)]).reshape(-1, 4, 2)
            local = to_local(bars, np.array([viewpoint.x + dx, viewpoint.y + dy]), viewpoint.heading + dh)
            r, _ = grid.polar
            layers.append((rasterize_boxes(grid, local) & (r <= range_m))[None])
        bev = np.concatenate(layers).view(np.uint8) * np.uint8(255)  # bools are bytes of 0 / 1
        return bev, seen, jitter

    def map_masks(self, world: WorldState) -> np.ndarray:
        """(4, H, W) uint8 {0, 1} clean layers MAP_LAYERS at the exact ego pose."""
        bits = crop_bits(self.raster, self.config.grid, world.ego.x, world.ego.y, world.ego.heading)
        return unpack(bits, range(len(MAP_LAYERS)))
