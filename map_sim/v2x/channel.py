"""The radio link between a roadside unit and the ego: latency, loss, a bandwidth cap, range.

Every message the unit offers is decided at send time, in send order, by the channel's own
seeded generator, so an episode's deliveries are reproducible and do not depend on what the
planner does with them:

- over the bandwidth cap: a token bucket refilled at ``bandwidth_bps`` bytes per second of
  simulated time and holding at most one second's worth; a message larger than the tokens
  left is not sent at all (dropped whole, never downsampled: the planner keeps the last
  message that fitted, and the drop is counted);
- out of range (``range_m``, unit to ego at send time): sent, not received;
- lost: independently with probability ``loss``, or, with ``burst`` > 1, by a two-state
  Gilbert–Elliott chain whose bad state loses every message and good state none, with mean
  loss ``loss`` and mean burst length ``burst`` messages;
- otherwise it arrives ``latency_ms`` later, rounded to whole simulator frames (a message
  carries its capture time; what arrives is as old as it says).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DROP_REASONS = ("range", "bandwidth", "lost")


@dataclass(frozen=True)
class ChannelConfig:
    """latency_ms >= 0; loss in [0, 1); burst: mean length (messages) of a loss burst, 1 for
    independent losses; bandwidth_bps: bytes per second, None for no cap; range_m: None for
    no limit."""

    latency_ms: float = 0.0
    loss: float = 0.0
    burst: float = 1.0
    bandwidth_bps: float | None = None
    range_m: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.latency_ms) and self.latency_ms >= 0):
            raise ValueError(f"latency_ms must be a finite number >= 0, got {self.latency_ms!r}")
        if not 0 <= self.loss < 1:
            raise ValueError(f"loss must be in [0, 1), got {self.loss!r}")
        if not (math.isfinite(self.burst) and self.burst >= 1):
            raise ValueError(f"burst must be a mean burst length >= 1 message, got {self.burst!r}")
        if self.bandwidth_bps is not None and not (math.isfinite(self.bandwidth_bps) and self.bandwidth_bps > 0):
            raise ValueError(f"bandwidth_bps must be a finite number > 0 (or none), got {self.bandwidth_bps!r}")
        if self.range_m is not None and not (math.isfinite(self.range_m) and self.range_m > 0):
            raise ValueError(f"range_m must be a finite number > 0 (or none), got {self.range_m!r}")

    def latency_frames(self, sim_dt: float) -> int:
        """The latency in whole simulator frames of ``sim_dt`` s (nearest)."""
        return int(round(self.latency_ms / 1000.0 / sim_dt))

    @property
    def gilbert_elliott(self) -> tuple[float, float]:
        """(p, r): the chain's good-to-bad and bad-to-good probabilities per message. The bad
        state's mean stay is 1/r = ``burst`` and its stationary share p/(p + r) = ``loss``."""
        r = 1.0 / self.burst
        return self.loss * r / (1.0 - self.loss), r


@dataclass(frozen=True)
class Delivery:
    """What became of one message offered at ``sent_s`` with ``size_bytes``: ``arrival_s`` its
    arrival time, or None with ``dropped`` one of DROP_REASONS ("bandwidth": never sent;
    "range", "lost": sent, not received)."""

    sent_s: float
    size_bytes: int
    arrival_s: float | None
    dropped: str = ""

    @property
    def on_air(self) -> bool:
        """Whether the message was transmitted (all but a bandwidth drop)."""
        return self.dropped != "bandwidth"

    @property
    def received(self) -> bool:
        return self.arrival_s is not None


class Channel:
    """One episode's link; ``send`` decides each message in send order."""

    def __init__(self, config: ChannelConfig, sim_dt: float, seed: int) -> None:
        self.config = config
        self.delay_s = config.latency_frames(sim_dt) * sim_dt
        self._rng = np.random.default_rng([seed, 0x5EED, 0x2])
        self._bad = False  # Gilbert–Elliott state
        self._tokens = config.bandwidth_bps  # a full bucket: one second's worth
        self._last_s: float | None = None

    def send(self, time_s: float, size_bytes: int, distance_m: float) -> Delivery:
        cfg = self.config
        draw = self._rng.random()  # one draw per message, whatever decides it: the sequence stays aligned
        if cfg.bandwidth_bps is not None:
            if self._last_s is not None:
                self._tokens = min(cfg.bandwidth_bps, self._tokens + (time_s - self._last_s) * cfg.bandwidth_bps)
            self._last_s = time_s
        if cfg.burst > 1:
            p, r = cfg.gilbert_elliott
            self._bad = draw >= r if self._bad else draw < p
            lost = self._bad
        else:
            lost = draw < cfg.loss
        if cfg.bandwidth_bps is not None:
            if size_bytes > self._tokens + 1e-6:  # frame times are sums of floats: 0.5 - 0.4 < 0.1
                return Delivery(time_s, size_bytes, None, "bandwidth")
            self._tokens -= size_bytes
        if cfg.range_m is not None and distance_m > cfg.range_m:
            return Delivery(time_s, size_bytes, None, "range")
        if lost:
            return Delivery(time_s, size_bytes, None, "lost")
        return Delivery(time_s, size_bytes, time_s + self.delay_s)
