"""Harness overhead per simulator step against the bare highway-env simulation step.

Runs the expert closed loop on intersection-v1 and splits wall time into: the bare
highway-env simulation (``road.act`` + ``road.step`` + the env's traffic spawning, timed by
wrapping exactly those calls), the planner (``policy.act``, excluded), and everything else:
snapshots, observation synthesis, tracker, termination checks and logging. Prints the
overhead as a fraction of the bare simulation step (target <= 5 %, issue 15).

    python benchmarks/bench_harness.py [--episodes 5]
"""

from __future__ import annotations

import argparse
import time

from map_sim.policy import make_policy
from map_sim.rollout import ClosedLoop
from map_sim.scenarios import get_scenario


class Stopwatch:
    def __init__(self) -> None:
        self.total = 0.0

    def wrap(self, fn):
        def timed(*args, **kwargs):
            t = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total += time.perf_counter() - t

        return timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--scenario", default="intersection")
    args = parser.parse_args()

    spec = get_scenario(args.scenario)
    loop = ClosedLoop(spec)
    policy = make_policy("expert")
    sim, planner = Stopwatch(), Stopwatch()
    act = planner.wrap(policy.act)
    steps, wall = 0, 0.0
    loop.reset(0)
    loop.observe(True)  # untimed: the first observation in a process loads the compiled raster loops
    for seed in range(args.episodes):
        loop.reset(seed)
        env = loop.backend._env  # the benchmark alone reaches in, to time the bare simulation
        env.road.act = sim.wrap(env.road.act)
        env.road.step = sim.wrap(env.road.step)
        env._spawn_vehicle = sim.wrap(env._spawn_vehicle) if hasattr(env, "_spawn_vehicle") else None
        if hasattr(env, "_clear_vehicles"):
            env._clear_vehicles = sim.wrap(env._clear_vehicles)
        policy.reset(seed)
        t0 = time.perf_counter()
        while True:
            obs = loop.observe(policy.needs_privileged)
            if loop.advance(act(obs)):
                break
        wall += time.perf_counter() - t0
        steps += len(loop.frames) - 1
    loop.close()
    harness = wall - sim.total - planner.total
    print(f"scenario {spec.id}, {args.episodes} expert episodes, {steps} simulator steps at 10 Hz, planner at 2 Hz")
    print(f"bare highway-env simulation: {sim.total / steps * 1e3:6.3f} ms/step")
    print(f"planner (excluded):          {planner.total / steps * 1e3:6.3f} ms/step")
    print(f"harness:                     {harness / steps * 1e3:6.3f} ms/step")
    print(f"overhead (harness / bare simulation): {harness / sim.total:6.1%}  (target <= 5 %, issue 15)")


if __name__ == "__main__":
    main()
