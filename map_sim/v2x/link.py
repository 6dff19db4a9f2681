"""One episode's cooperation: every roadside unit offers a message at every simulator frame,
its channel decides each one, and at a planner call the ego gets, from each unit, the latest
message that has arrived, moved into its frame.

A message is rendered only when it is the one used (its size, which the channel needs at send
time, is known without rendering: fixed for rasters, the count of agents the unit sees for
boxes), and each frame's perception noise comes from its own generator, so rendering lazily
gives the same message as rendering every frame would. Every message still goes through
``payload.encode`` and ``decode``: what the ego uses is what the bytes carry.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from map_sim.geometry import rotation, to_local, wrap_angle
from map_sim.observe.map_mask import MAP_LAYERS, crop_bits, unpack
from map_sim.types import AGENT_VEHICLE, Agents, EgoState, ScenarioContext, WorldState
from map_sim.v2x.channel import Channel, ChannelConfig, Delivery
from map_sim.v2x.fusion import ReceivedMessage, to_ego
from map_sim.v2x.payload import PAYLOADS, UnitMessage, decode, encode, message_size
from map_sim.v2x.units import RoadsideUnit


@dataclass(frozen=True)
class V2XConfig:
    """``payload``: what every unit sends (``payload.PAYLOADS``; "none" switches cooperation
    off and leaves every observation as it was); ``channel``: the link's latency, loss,
    bandwidth cap and range."""

    payload: str = "none"
    channel: ChannelConfig = field(default_factory=ChannelConfig)

    def __post_init__(self) -> None:
        if self.payload not in PAYLOADS:
            raise ValueError(f"payload must be one of {', '.join(PAYLOADS)}, got {self.payload!r}")

    @property
    def active(self) -> bool:
        return self.payload != "none"


@dataclass(frozen=True)
class V2XTraffic:
    """An episode's messages: ``deliveries[u][k]`` what became of unit ``units[u]``'s message
    of frame k."""

    payload: str
    units: tuple[str, ...]
    deliveries: tuple[tuple[Delivery, ...], ...]


def with_ego(world: WorldState) -> Agents:
    """The world's agents plus the ego as one more slot (id -2): what a roadside unit sees."""
    a, e = world.agents, world.ego
    return Agents(
        ids=np.append(a.ids, -2), xy=np.vstack([a.xy, e.xy]), heading=np.append(a.heading, e.heading),
        speed=np.append(a.speed, e.speed), length=np.append(a.length, e.length), width=np.append(a.width, e.width),
        valid=np.append(a.valid, True), kind=np.append(a.kind, np.int8(AGENT_VEHICLE)),
    )


def latest_arrived(deliveries: Sequence[Delivery], now_s: float) -> int | None:
    """The latest frame whose message in ``deliveries`` (one per frame, in frame order) was
    received by ``now_s``; None if none was. Scanned from the latest frame back, so a planner
    call looks back a few frames (the latency's), not over the whole episode."""
    for k in range(len(deliveries) - 1, -1, -1):
        d = deliveries[k]
        if d.received and d.arrival_s <= now_s + 1e-9:
            return k
    return None


class V2XLink:
    """Per episode: ``reset`` with the context and its units, then ``receive`` at each planner
    call. ``builder`` is the episode's observation builder: a unit perceives by its perception
    model (``render``, ``seen_agents``), from its own pose and range."""

    def __init__(self, config: V2XConfig, builder) -> None:
        self.config = config
        self.builder = builder
        self.grid = builder.config.grid
        channels = len(builder.config.channels) if config.payload == "bev" else len(MAP_LAYERS)
        self.raster_shape = (channels, self.grid.size, self.grid.size)

    def reset(self, context: ScenarioContext, units: tuple[RoadsideUnit, ...]) -> None:
        self.context, self.units = context, units
        self.channels = [Channel(self.config.channel, context.sim_dt, context.seed * 1009 + u) for u in range(len(units))]
        self.deliveries: list[list[Delivery]] = [[] for _ in units]
        self._cache: dict[tuple[int, int], UnitMessage] = {}

    def traffic(self, history: Sequence[WorldState]) -> V2XTraffic:
        """Every message of the episode's frames ``history`` (the units send whether or not a
        planner call follows)."""
        self._send(history)
        return V2XTraffic(self.config.payload, tuple(u.id for u in self.units), tuple(map(tuple, self.deliveries)))

    def _send(self, history: Sequence[WorldState]) -> None:
        """Each unit's message of every frame of ``history`` not sent yet, in frame order."""
        for k in range(len(self.deliveries[0]) if self.units else len(history), len(history)):
            world = history[k]
            for u, (unit, channel) in enumerate(zip(self.units, self.channels)):
                distance = float(np.hypot(*(world.ego.xy - unit.xy)))
                self.deliveries[u].append(channel.send(world.time, self._size(world, unit), distance))

    def receive(self, history: Sequence[WorldState]) -> tuple[ReceivedMessage, ...]:
        """Every unit's latest arrived message at ``history[-1]``, in the ego frame then."""
        self._send(history)
        now = history[-1]
        out = []
        for u, unit in enumerate(self.units):
            k = latest_arrived(self.deliveries[u], now.time)
            if k is not None:
                message = self._message(history, u, k)
                out.append(to_ego(message, unit, now.ego, now.time, self.grid, self.builder.config.channels))
        return tuple(out)

    def _viewpoint(self, unit: RoadsideUnit) -> EgoState:
        return EgoState(unit.x, unit.y, unit.heading, 0.0)

    def _size(self, world: WorldState, unit: RoadsideUnit) -> int:
        boxes = 0
        if self.config.payload == "boxes":
            boxes = int(self.builder.seen_agents(self._viewpoint(unit), with_ego(world), unit.range_m).sum())
        return message_size(self.config.payload, self.raster_shape, boxes)

    def _message(self, history: Sequence[WorldState], u: int, k: int) -> UnitMessage:
        """Unit ``u``'s message of frame ``k``, through its bytes and back (cached)."""
        key = (u, k)
        if key not in self._cache:
            self._cache[key] = decode(encode(self._capture(history, u, k)), self.raster_shape)
        return self._cache[key]

    def _capture(self, history: Sequence[WorldState], u: int, k: int) -> UnitMessage:
        """What unit ``u`` sends at frame ``k``, in its own frame."""
        unit, world, view = self.units[u], history[k], self._viewpoint(self.units[u])
        rng = np.random.default_rng([self.context.seed, 0x25B, u, k])  # frame k's own noise
        payload = self.config.payload
        if payload == "map":  # the unit's map, exact (it is static), within its range
            bits = crop_bits(self.builder.raster, self.grid, unit.x, unit.y, unit.heading)
            r, _ = self.grid.polar
            layers = unpack(bits, range(len(MAP_LAYERS))) * (r <= unit.range_m)
            return UnitMessage(payload, u, world.time, raster=layers.astype(np.uint8))
        agents = with_ego(world)
        if payload == "boxes":  # the boxes it sees, with the perception model's position noise
            seen = self.builder.seen_agents(view, agents, unit.range_m)
            jitter = rng.normal(0.0, self.builder.config.perception.jitter_m, (agents.capacity, 2))
            boxes = np.column_stack([
                to_local(agents.xy[seen] + jitter[seen], unit.xy, unit.heading),
                wrap_angle(agents.heading[seen] - unit.heading),
                agents.length[seen],
                agents.width[seen],
                agents.velocity[seen] @ rotation(-unit.heading).T,
            ]).astype(np.float32)
            return UnitMessage(payload, u, world.time, boxes=boxes.reshape(-1, 7), ids=agents.ids[seen].astype(np.int32))
        frames = [with_ego(history[k - back]) for back in self.builder.history_steps(k + 1)]
        bev, _, _ = self.builder.render(view, agents, frames, world.signals, rng, unit.range_m)
        return UnitMessage(payload, u, world.time, raster=(bev > 0).astype(np.uint8))
