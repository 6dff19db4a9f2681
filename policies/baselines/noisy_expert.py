"""Noisy expert: the privileged expert's plan, pushed sideways by a slowly wandering offset.

A data-collection driver (DART-style): driving with it visits states off the expert's path,
which `map-sim collect --driver noisy-expert` then labels with the clean expert's plan, so a
learned planner sees how to recover to the path without a learned model in the loop. The
offset is an Ornstein–Uhlenbeck process advanced at each plan call by the simulation time
since the previous call (so its correlation time holds at any planner rate), seeded by the
episode seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from map_sim.types import PLAN_DT, PLAN_TIMES, Observation, Plan
from policies.baselines.expert import ExpertPolicy


@dataclass(frozen=True)
class NoiseConfig:
    sigma_m: float = 0.6  # stationary standard deviation of the lateral offset
    tau_s: float = 3.0  # correlation time of the offset
    ramp_s: float = 1.0  # the plan reaches the offset this long into its horizon


class NoisyExpertPolicy:
    """Expert plan + lateral offset d (m, ego-frame y, left positive), ramped in over ``ramp_s``."""

    name = "noisy-expert"
    needs_privileged = True

    def __init__(self, noise: NoiseConfig | None = None) -> None:
        self.noise = noise or NoiseConfig()
        self.expert = ExpertPolicy()
        self.reset(0)

    def reset(self, seed: int) -> None:
        self.expert.reset(seed)
        self._rng = np.random.default_rng([seed, 0xDA27])
        self.offset_m = float(self._rng.normal(0.0, self.noise.sigma_m))
        self._last_time: float | None = None

    def step_offset(self, dt_s: float = PLAN_DT) -> float:
        """Advance the offset by ``dt_s`` seconds (exact OU transition; stationary std sigma)."""
        n = self.noise
        keep = np.exp(-dt_s / n.tau_s)
        self.offset_m = keep * self.offset_m + n.sigma_m * np.sqrt(1 - keep**2) * float(self._rng.normal())
        return self.offset_m

    def act(self, observation: Observation) -> Plan:
        plan = self.expert.act(observation)
        # The first call of an episode advances one plan period from the stationary draw.
        self.step_offset(PLAN_DT if self._last_time is None else observation.time - self._last_time)
        self._last_time = observation.time
        waypoints = plan.waypoints.copy()
        waypoints[:, 1] += self.offset_m * np.minimum(PLAN_TIMES / self.noise.ramp_s, 1.0)
        return Plan(waypoints, dt=plan.dt, info={**plan.info, "offset_m": self.offset_m})
