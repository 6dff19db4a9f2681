"""Constant velocity: keep the current speed and heading for the whole horizon."""

from __future__ import annotations

import numpy as np

from map_sim.types import PLAN_TIMES, Observation, Plan


class ConstantVelocityPolicy:
    """Straight ahead at the CAN-bus speed; ignores the map, the command and other agents."""

    name = "constant-velocity"
    needs_privileged = False

    def reset(self, seed: int) -> None:
        pass

    def act(self, observation: Observation) -> Plan:
        x = observation.can_bus.speed * PLAN_TIMES
        return Plan(np.stack([x, np.zeros_like(x)], -1))
