"""BEV + map-mask synthesis against highway-env's OccupancyGrid (with its on_road layer).

Both observe the same simulator states on the same grid (200 × 200 cells of 0.512 m, ego-
aligned). Prints the median time per observation of each and their ratio (target >= 50x).

    python benchmarks/bench_observation.py [--states 40] [--scenario intersection-v1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from map_sim.backends.highway import HighwayBackend
from map_sim.observe.builder import ObservationBuilder
from map_sim.scenarios import get_scenario
from map_sim.types import Control

OCCUPANCY = {
    "type": "OccupancyGrid",
    "features": ["presence", "on_road"],
    "grid_size": [[-51.2, 51.2], [-51.2, 51.2]],
    "grid_step": [0.512, 0.512],
    "absolute": False,
    "align_to_vehicle_axes": True,
    "as_image": False,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default="intersection-v1", help="a highway-env scenario")
    args = parser.parse_args()

    from highway_env.envs.common.observation import observation_factory

    backend = HighwayBackend()
    spec = get_scenario(args.scenario)
    ctx, world = backend.reset(spec, args.seed, 10)
    env = backend._env  # the benchmark alone reaches into the adapter, to observe the same states
    occupancy = observation_factory(env, OCCUPANCY)
    builder = ObservationBuilder()
    builder.reset(ctx)
    builder.build([world], privileged=True)  # map raster built once per map, as in a run

    history = [world]
    ours, theirs = [], []
    for _ in range(args.states):
        for _ in range(5):  # one planner interval of 10 Hz simulation
            history.append(backend.step(Control(0.0, 0.0)))
        t0 = time.perf_counter()
        builder.build(history, privileged=True)
        t1 = time.perf_counter()
        occupancy.observe()
        t2 = time.perf_counter()
        ours.append(t1 - t0)
        theirs.append(t2 - t1)
    backend.close()
    o, h = np.median(ours) * 1e3, np.median(theirs) * 1e3
    print(f"states observed:                  {args.states} ({spec.id}, seed {args.seed})")
    print(f"map-sim BEV + map masks:          {o:7.2f} ms median")
    print(f"highway-env OccupancyGrid+on_road:{h:7.2f} ms median")
    print(f"ratio (OccupancyGrid / map-sim):  {h / o:7.1f}x  (target >= 50x)")


if __name__ == "__main__":
    main()
