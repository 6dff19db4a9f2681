"""BEV + map-mask synthesis against highway-env's OccupancyGrid (with its on_road layer).

Both observe the same simulator states on the same grid (200 × 200 cells of 0.512 m, ego-
aligned). Prints the median time per observation of each and their ratio (target >= 50x),
and where map-sim's time goes: each stage the builder calls, timed in place over the same
states (so the stages add up to the build less its own glue).

    python benchmarks/bench_observation.py [--states 40] [--scenario intersection-v1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from bench_harness import Stopwatch  # benchmarks/ is on the path when a script here runs

from map_sim.backends.highway import HighwayBackend
from map_sim.observe import builder as builder_module
from map_sim.observe.builder import ObservationBuilder
from map_sim.scenarios import get_scenario
from map_sim.types import Control

# The builder's stages, as it imports them: timed in place for the profile.
STAGES = (
    "crop_bits", "agent_layers", "route_command", "occlusion_ranges", "visible_mask",
    "visible_agents", "dropout_mask", "can_bus_from_poses", "to_local",
)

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
    profile(builder, history)


def profile(builder: ObservationBuilder, history: list, repeats: int = 5) -> None:
    """Mean ms per observation of each stage of ``builder.build`` at every planner step of
    ``history``, timed by wrapping the functions the builder module calls."""
    watches = {name: Stopwatch() for name in STAGES}
    originals = {name: getattr(builder_module, name) for name in STAGES}
    for name, fn in originals.items():
        setattr(builder_module, name, watches[name].wrap(fn))
    histories = [history[: k + 1] for k in range(5, len(history), 5)]
    t0 = time.perf_counter()
    for _ in range(repeats):
        for history in histories:
            builder.build(history, privileged=True)
    total = time.perf_counter() - t0
    for name, fn in originals.items():
        setattr(builder_module, name, fn)
    n = repeats * len(histories)
    print(f"where map-sim's build goes ({n} builds, {total / n * 1e3:.2f} ms each with the timers):")
    spent = {name: watch.total for name, watch in watches.items()}
    for name, t in sorted(spent.items(), key=lambda kv: -kv[1]):
        print(f"  {name:20s} {t / n * 1e3:6.3f} ms  {t / total:5.1%}")
    rest = total - sum(spent.values())
    print(f"  {'the rest (glue)':20s} {rest / n * 1e3:6.3f} ms  {rest / total:5.1%}")


if __name__ == "__main__":
    main()
