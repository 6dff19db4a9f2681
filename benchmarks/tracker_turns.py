"""How far the tracker strays from a right-angle turn: the largest lateral error (m) of
highway-env's kinematic bicycle (a 5 m box, as the ego) through a 90° left turn between two
straights, driven at constant speed and replanned along the path every 0.5 s, as the expert
plans it.

    python benchmarks/tracker_turns.py [--radii 6.4 9 12 20] [--speeds 3 5 8]
"""

from __future__ import annotations

import argparse

import numpy as np

from map_sim.control import TRACKER_LAW, WorldPlan, track
from map_sim.geometry import interpolate_polyline, polyline_arclength, project_to_polyline, to_local
from map_sim.kinematics import bicycle_step
from map_sim.types import PLAN_DT, PLAN_STEPS, EgoState, Plan

SIM_DT = 0.1


def turn(radius: float) -> np.ndarray:
    """(N, 2) m: 30 m straight east, a quarter circle of ``radius`` to the north, 30 m north."""
    arc = np.linspace(0.0, np.pi / 2, 200)
    return np.concatenate([
        np.stack([np.linspace(-10.0, 20.0, 60), np.zeros(60)], 1)[:-1],
        np.stack([20.0 + radius * np.sin(arc), radius - radius * np.cos(arc)], 1),
        np.stack([np.full(40, 20.0 + radius), radius + np.linspace(0.0, 30.0, 41)[1:]], 1),
    ])


def worst_lateral_error(radius: float, speed: float) -> float:
    path = turn(radius)
    s = polyline_arclength(path)
    ego, worst = EgoState(0.0, 0.0, 0.0, speed), 0.0
    steps_per_plan = int(round(0.5 / SIM_DT))
    for k in range(int((s[-1] - 15.0) / speed / SIM_DT)):
        if k % steps_per_plan == 0:
            ahead = project_to_polyline(ego.xy[None], path, s)[0] + speed * PLAN_DT * np.arange(1, PLAN_STEPS + 1)
            plan = Plan(to_local(interpolate_polyline(path, s, ahead), ego.xy, ego.heading))
            anchored = WorldPlan.from_plan(plan, ego, k * SIM_DT)
        ego = bicycle_step(ego, track(anchored, ego, k * SIM_DT), SIM_DT)
        worst = max(worst, abs(float(project_to_polyline(ego.xy[None], path, s)[1][0])))
    return worst


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--radii", type=float, nargs="+", default=[6.4, 9.0, 12.0, 20.0])
    parser.add_argument("--speeds", type=float, nargs="+", default=[3.0, 5.0, 8.0])
    args = parser.parse_args()
    print(f"tracker law {TRACKER_LAW}: largest lateral error (m) through a 90° turn")
    print("radius m | " + " | ".join(f"{v:g} m/s" for v in args.speeds))
    for radius in args.radii:
        print(f"{radius:8g} | " + " | ".join(f"{worst_lateral_error(radius, v):.2f}" for v in args.speeds))


if __name__ == "__main__":
    main()
