"""Constant velocity: keep the current speed and heading for the whole horizon."""

from __future__ import annotations

import numpy as np

from map_sim.types import PLAN_DT, PLAN_STEPS, Observation, Plan


class ConstantVelocityPolicy:
    """Straight ahead at the CAN-bus speed; ignores the map, the command and other agents."""

    name = "constant-velocity"
    needs_privileged = False

    def reset(self, seed: int) -> None:
        pass

    def act(self, observation: Observation) -> Plan:
        t = np.arange(1, PLAN_STEPS + 1) * PLAN_DT
        x = observation.can_bus.speed * t
        return Plan(np.stack([x, np.zeros_like(x)], -1))
