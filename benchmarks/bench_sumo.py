"""SUMO backend steps/s against bare libsumo stepping, with about 200 vehicles, in one process.

Bare: libsumo alone runs the scenario's network, SUMO options and seeded vehicle and
pedestrian demand (no ego, no reads) and only ``simulationStep`` is timed. Ours: ``SumoBackend.step`` (the ego placed with ``moveToXY``,
every vehicle and pedestrian read into the snapshot) and the termination checks at every
step, plus the full observation (BEV, map crop, CAN bus) either at the planner's 2 Hz, as the
closed loop builds it, or at every step. The ego brakes to a stop on its approach, so the
episode never ends and traffic keeps queueing. ``--demand`` sets each approach's vehicle rate.
Target: ours >= 50 % of bare.

    python benchmarks/bench_sumo.py [--steps 600] [--seed 100000] [--demand 0.9] [--rounds 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from map_sim import events
from map_sim.backends.sumo import SumoBackend, _libsumo, load_network, sumo_command
from map_sim.backends.sumo_networks import as_network
from map_sim.maps import GENERATORS
from map_sim.observe.builder import ObservationBuilder
from map_sim.scenarios import get_scenario
from map_sim.types import Control

HISTORY = 11  # world states the observation builder needs (1 s of agent history at 10 Hz)


VARIANTS = (("backend only", 0), ("backend + observe at 2 Hz", 5), ("backend + observe every step", 1))


def ours_rate(backend: SumoBackend, spec, seed: int, steps: int, every: int) -> tuple[tuple[float, float], int]:
    """Steps/s (wall clock, this process's CPU time) of ``backend`` with the termination
    checks, observing every ``every`` steps (0: never), and the vehicles in the network at the end."""
    ctx, world = backend.reset(spec, seed, 10)
    builder = ObservationBuilder()
    builder.reset(ctx)
    history = [world]
    t0, c0 = time.perf_counter(), time.process_time()
    for step in range(steps):
        # brake at 3 m/s² to a standstill and hold it (highway-env's bicycle would reverse)
        world = backend.step(Control(-min(3.0, max(world.ego.speed, 0.0) * 10), 0.0))
        history = history[-HISTORY + 1 :] + [world]
        if every and step % every == 0:
            builder.build(history)
        events.termination(world, ctx.road_map, ctx.route, ctx.time_limit_s, True)
    rate = (steps / (time.perf_counter() - t0), steps / (time.process_time() - c0))
    count = _libsumo().vehicle.getIDCount()
    backend.close()
    return rate, count


def bare_rate(backend: SumoBackend, spec, seed: int, steps: int) -> tuple[tuple[float, float], list[int]]:
    """Steps/s (wall clock, CPU time) of libsumo alone on the same network, options and demand,
    and its vehicle counts."""
    ts = _libsumo()
    layout = as_network(GENERATORS[spec.maps](spec.map_id(seed)))
    network = load_network(layout)
    ts.start(sumo_command(network.path, 0.1, seed))  # the same options, collision checks included
    backend.spawn_demand(ts, network, layout, spec, seed)
    for _ in range(int(20.0 / 0.1)):  # the backend's warm-up
        ts.simulationStep()
    counts = []
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        ts.simulationStep()
        counts.append(ts.vehicle.getIDCount())
    rate = (steps / (time.perf_counter() - t0), steps / (time.process_time() - c0))
    ts.close()
    return rate, counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-intersection-v1")
    parser.add_argument("--seed", type=int, default=100000, help="a dev episode")
    parser.add_argument("--steps", type=int, default=600, help="timed steps of each")
    parser.add_argument("--demand", type=float, default=0.9, help="vehicles/s per approach")
    parser.add_argument("--rounds", type=int, default=3, help="each variant's best of this many, interleaved")
    args = parser.parse_args()
    spec = get_scenario(args.scenario)
    backend = SumoBackend(demand_veh_s=(args.demand, args.demand))
    # Interleaved rounds, each variant's fastest kept: load from other processes on a shared
    # machine then slows every variant alike instead of whichever ran while it peaked. The CPU
    # time of this process (libsumo steps in it, on one thread) is what load disturbs least.
    best = {name: (0.0, 0.0) for name, _ in VARIANTS}
    best["bare"] = (0.0, 0.0)
    counts, bare_counts = [], []
    for _ in range(args.rounds):
        rate, bare_counts = bare_rate(backend, spec, args.seed, args.steps)
        best["bare"] = tuple(map(max, best["bare"], rate))
        for name, every in VARIANTS:
            rate, count = ours_rate(backend, spec, args.seed, args.steps, every)
            best[name] = tuple(map(max, best[name], rate))
            counts.append(count)

    bare = best.pop("bare")
    print(f"{spec.id} seed {args.seed}, map {spec.map_id(args.seed)}, {args.steps} steps each, demand "
          f"{args.demand}/s per approach, best of {args.rounds} interleaved rounds")
    print(f"vehicles while timed: bare {np.mean(bare_counts):.0f} mean, {max(bare_counts)} max; ours {min(counts)}-{max(counts)} at the end")
    print(f"{'':30s} {'wall steps/s':>12s} {'of bare':>8s} {'CPU steps/s':>12s} {'of bare':>8s}  (target >= 0.50)")
    print(f"{'bare libsumo':30s} {bare[0]:12.0f} {1:8.2f} {bare[1]:12.0f} {1:8.2f}")
    for name, (wall, cpu) in best.items():
        print(f"{name:30s} {wall:12.0f} {wall / bare[0]:8.2f} {cpu:12.0f} {cpu / bare[1]:8.2f}")


if __name__ == "__main__":
    main()
