"""Corrupted ego status: what a planner gets when its CAN bus is noisy, biased or drops frames.

MAP's adaptive weight leans on the ego-status query, and AD-MLP showed that ego status alone
scores well open loop; how much each head degrades when that status is wrong says how much it
relies on it. The perturbation acts on the ``CanBus`` a planner call gets, after it is computed
from the poses, with its own random generator per episode: the rest of the observation (the
perception noise of the BEV) is drawn exactly as without it, so a sweep compares the same
episodes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from map_sim.types import CanBus


@dataclass(frozen=True)
class EgoStatusPerturbation:
    """How the ego status reaching the planner is corrupted; all zero (the default): as measured.

    speed_noise m/s, accel_noise m/s² (each of accel_lon, accel_lat), yaw_rate_noise rad/s:
    standard deviations of zero-mean Gaussian noise drawn afresh at every planner call;
    speed_bias m/s: added to every speed reading (a miscalibrated wheel-speed sensor; the
    reading never goes below 0); drop: probability that a call's CAN frame is lost, so the
    planner gets the last frame it did receive again (stale values; the command, which comes
    from navigation rather than the CAN bus, stays current). The first call of an episode is
    never dropped: there is nothing to repeat yet.
    """

    speed_noise: float = 0.0
    accel_noise: float = 0.0
    yaw_rate_noise: float = 0.0
    speed_bias: float = 0.0
    drop: float = 0.0

    def __post_init__(self) -> None:
        for name in ("speed_noise", "accel_noise", "yaw_rate_noise"):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"EgoStatusPerturbation.{name} must be a finite number >= 0, got {getattr(self, name)}")
        if not math.isfinite(self.speed_bias):
            raise ValueError(f"EgoStatusPerturbation.speed_bias must be finite, got {self.speed_bias}")
        if not 0 <= self.drop < 1:
            raise ValueError(f"EgoStatusPerturbation.drop must be in [0, 1), got {self.drop}")

    @property
    def active(self) -> bool:
        return self != EgoStatusPerturbation()


class EgoStatusChannel:
    """One episode's CAN bus as the planner receives it: ``__call__(can_bus)`` at each planner
    call, in order. Seeded by the episode seed; the identity (no random draws) when the
    perturbation is not active."""

    def __init__(self, perturbation: EgoStatusPerturbation, seed: int) -> None:
        self.perturbation = perturbation
        self._active = perturbation.active  # once: every planner call asks
        self._rng = np.random.default_rng([seed, 0xCA9B])
        self._last: CanBus | None = None

    def __call__(self, can_bus: CanBus) -> CanBus:
        if not self._active:
            return can_bus
        p = self.perturbation
        # Every call draws the same numbers whatever is enabled, so one setting's episodes see
        # the same draws at every level of another.
        dropped, noise = self._rng.random() < p.drop, self._rng.normal(size=4)
        if dropped and self._last is not None:
            return dataclasses.replace(self._last, command=can_bus.command)
        out = dataclasses.replace(
            can_bus,
            speed=max(0.0, can_bus.speed + p.speed_bias + p.speed_noise * noise[0]),
            accel_lon=can_bus.accel_lon + p.accel_noise * noise[1],
            accel_lat=can_bus.accel_lat + p.accel_noise * noise[2],
            yaw_rate=can_bus.yaw_rate + p.yaw_rate_noise * noise[3],
        )
        self._last = out
        return out
