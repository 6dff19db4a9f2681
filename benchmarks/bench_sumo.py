"""SUMO backend steps/s against bare libsumo stepping, with about 200 vehicles, in one process.

Bare: libsumo alone runs the scenario's network, SUMO options and seeded vehicle and
pedestrian demand (no ego, no reads) and only ``simulationStep`` is timed. Ours: ``SumoBackend.step`` (the ego placed with ``moveToXY``,
every vehicle and pedestrian read into the snapshot) and the termination checks at every
step, plus the full observation (BEV, map crop, CAN bus) either at the planner's 2 Hz, as the
closed loop builds it, or at every step. The ego brakes to a stop on its approach, so the
episode never ends and traffic keeps queueing. ``--demand`` sets each approach's vehicle rate.
Target: ours >= 50 % of bare.

    python benchmarks/bench_sumo.py [--steps 600] [--seed 100000] [--demand 0.9]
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sumo-intersection-v1")
    parser.add_argument("--seed", type=int, default=100000, help="a dev episode")
    parser.add_argument("--steps", type=int, default=600, help="timed steps of each")
    parser.add_argument("--demand", type=float, default=0.9, help="vehicles/s per approach")
    args = parser.parse_args()
    spec = get_scenario(args.scenario)
    backend = SumoBackend(demand_veh_s=(args.demand, args.demand))

    ts = _libsumo()
    ours, counts = {}, []
    for name, every in (("backend only", 0), ("backend + observe at 2 Hz", 5), ("backend + observe every step", 1)):
        ctx, world = backend.reset(spec, args.seed, 10)
        builder = ObservationBuilder()
        builder.reset(ctx)
        history = [world]
        t0 = time.perf_counter()
        for step in range(args.steps):
            # brake at 3 m/s² to a standstill and hold it (highway-env's bicycle would reverse)
            world = backend.step(Control(-min(3.0, max(world.ego.speed, 0.0) * 10), 0.0))
            history = history[-HISTORY + 1 :] + [world]
            if every and step % every == 0:
                builder.build(history)
            events.termination(world, ctx.road_map, ctx.route, ctx.time_limit_s, True)
        ours[name] = args.steps / (time.perf_counter() - t0)
        counts.append(ts.vehicle.getIDCount())
        backend.close()

    # Bare: the same network and demand, libsumo stepping alone.
    layout = as_network(GENERATORS[spec.maps](spec.map_id(args.seed)))
    network = load_network(layout)
    ts.start(sumo_command(network.path, 0.1, args.seed))  # the same options, collision checks included
    backend._spawn_traffic(ts, network, spec, args.seed)  # the benchmark alone reaches in
    backend._spawn_pedestrians(ts, network, layout, spec, args.seed)
    for _ in range(int(20.0 / 0.1)):  # the backend's warm-up
        ts.simulationStep()
    bare_counts = []
    t0 = time.perf_counter()
    for _ in range(args.steps):
        ts.simulationStep()
        bare_counts.append(ts.vehicle.getIDCount())
    bare_s = time.perf_counter() - t0
    ts.close()

    bare_rate = args.steps / bare_s
    print(f"{spec.id} seed {args.seed}, map {spec.map_id(args.seed)}, {args.steps} steps each, demand {args.demand}/s per approach")
    print(f"vehicles while timed: bare {np.mean(bare_counts):.0f} mean, {max(bare_counts)} max; ours {min(counts)}-{max(counts)} at the end")
    print(f"{'bare libsumo':30s} {bare_rate:7.0f} steps/s")
    for name, rate in ours.items():
        print(f"{name:30s} {rate:7.0f} steps/s  = {rate / bare_rate:.2f} of bare (target >= 0.50)")


if __name__ == "__main__":
    main()
