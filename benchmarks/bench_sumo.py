"""SUMO backend steps/s against bare libsumo stepping, with about 200 vehicles, in one process.

Bare: libsumo alone runs the scenario's network, SUMO options and seeded vehicle and
pedestrian demand (no ego, no reads) and only ``simulationStep`` is timed. Ours:
``SumoBackend.step`` (the ego placed with ``moveToXY``, every agent within the sensing range
read into the snapshot) and the termination checks at every step, plus the full observation
(BEV, map crop, CAN bus) either at the planner's 2 Hz, as the closed loop builds it, or at
every step. The ego brakes to a stop on its approach, so the episode never ends and traffic
keeps queueing. ``--demand`` sets each approach's vehicle rate; ``--maps`` benches that many
consecutive seeds, one map each, since how many vehicles a map holds (~100 to ~260 on the
arterial's dev maps) moves the ratio. Target: ours >= 50 % of bare with about 200 vehicles.

    python benchmarks/bench_sumo.py [--scenario sumo-intersection-v1] [--seed 100000] [--maps 1]
        [--steps 600] [--demand 0.9] [--rounds 3]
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
    builder.build(history)  # untimed: the first build in a process loads the compiled raster loops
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


def bench_map(backend: SumoBackend, spec, seed: int, steps: int, rounds: int) -> tuple[dict, list[int]]:
    """Each variant's best (wall, CPU) steps/s on ``seed``'s map over ``rounds`` interleaved
    rounds, and bare libsumo's vehicle counts while timed.

    Interleaved, each variant's fastest kept: load from other processes on a shared machine
    then slows every variant alike instead of whichever ran while it peaked. The CPU time of
    this process (libsumo steps in it, on one thread) is what load disturbs least."""
    best = {name: (0.0, 0.0) for name in ("bare", *(name for name, _ in VARIANTS))}
    counts: list[int] = []
    for _ in range(rounds):
        rate, counts = bare_rate(backend, spec, seed, steps)
        best["bare"] = tuple(map(max, best["bare"], rate))
        for name, every in VARIANTS:
            rate, _ = ours_rate(backend, spec, seed, steps, every)
            best[name] = tuple(map(max, best[name], rate))
    return best, counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-intersection-v1")
    parser.add_argument("--seed", type=int, default=100000, help="a dev episode (its map and demand)")
    parser.add_argument("--maps", type=int, default=1, help="bench this many consecutive seeds from --seed, one map each")
    parser.add_argument("--steps", type=int, default=600, help="timed steps of each")
    parser.add_argument("--demand", type=float, default=0.9, help="vehicles/s per approach")
    parser.add_argument("--rounds", type=int, default=3, help="each variant's best of this many, interleaved")
    args = parser.parse_args()
    spec = get_scenario(args.scenario)
    backend = SumoBackend(demand_veh_s=(args.demand, args.demand))
    print(f"{spec.id}, {args.steps} steps each, demand {args.demand}/s per approach, best of {args.rounds} "
          f"interleaved rounds; CPU steps/s of this process as a fraction of bare (wall clock in brackets); target >= 0.50")
    names = [name for name, _ in VARIANTS]
    print(f"{'seed':>7s} {'map':>5s} {'junctions':>9s} {'vehicles':>8s} {'bare CPU steps/s':>16s}  " + "  ".join(f"{n:>16s}" for n in names))
    for seed in range(args.seed, args.seed + args.maps):
        best, counts = bench_map(backend, spec, seed, args.steps, args.rounds)
        bare = best.pop("bare")
        junctions = len(as_network(GENERATORS[spec.maps](spec.map_id(seed))).junctions)
        ratios = "  ".join(f"{best[n][1] / bare[1]:9.2f} ({best[n][0] / bare[0]:.2f})" for n in names)
        print(f"{seed:7d} {spec.map_id(seed):5d} {junctions:9d} {np.mean(counts):8.0f} {bare[1]:16.0f}  {ratios}", flush=True)


if __name__ == "__main__":
    main()
