"""The ego's motion where our code integrates it (SUMO, log replay): highway-env's kinematic
bicycle about the box centre, so the tracker's gains suit every backend alike."""

from __future__ import annotations

import numpy as np

from map_sim.types import Control, EgoState

MIN_SPEED, MAX_SPEED = -40.0, 40.0  # highway-env's Vehicle speed clip (m/s)


def bicycle_step(ego: EgoState, control: Control, dt: float) -> EgoState:
    """The ego ``dt`` s later under ``control``, as highway-env's ``Vehicle.step`` integrates it:
    slip angle beta = atan(tan(steering) / 2), position along heading + beta at the old speed,
    yaw rate v sin(beta) / (L / 2), then the speed."""
    steering = float(control.steering)
    beta = np.arctan(0.5 * np.tan(steering))
    speed = ego.speed
    acceleration = float(control.acceleration)
    if speed > MAX_SPEED:
        acceleration = min(acceleration, MAX_SPEED - speed)
    elif speed < MIN_SPEED:
        acceleration = max(acceleration, MIN_SPEED - speed)
    x = ego.x + speed * np.cos(ego.heading + beta) * dt
    y = ego.y + speed * np.sin(ego.heading + beta) * dt
    heading = ego.heading + speed * np.sin(beta) / (ego.length / 2) * dt
    return EgoState(float(x), float(y), float(heading), float(speed + acceleration * dt), ego.length, ego.width)
