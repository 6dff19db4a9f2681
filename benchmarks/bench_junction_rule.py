"""The generated junction's right-of-way rule against highway-env's, on the same states.

Records the road (every car, deep-copied) at each planner call of a few expert episodes of
``intersection-v2``, then times ``CommittedJunctionRoad.enforce_road_rules`` (each car
predicted once, far pairs skipped in one vectorised pass) against the reference,
highway-env's ``RegulatedRoad.enforce_road_rules`` (each pair predicts both its cars), on
fresh copies of those states, interleaved, and checks the two reach the same yields.

    python benchmarks/bench_junction_rule.py [--episodes 6] [--repeats 3]
"""

from __future__ import annotations

import argparse
import copy
import time

from highway_env.road.regulation import RegulatedRoad

from map_sim.policy import make_policy
from map_sim.rollout import ClosedLoop
from map_sim.scenarios import get_scenario


def record_states(episodes: int) -> list:
    loop, policy = ClosedLoop(get_scenario("intersection-v2")), make_policy("expert")
    states = []
    for seed in range(100000, 100000 + episodes):  # dev seeds
        loop.reset(seed)
        policy.reset(seed)
        while True:
            states.append(copy.deepcopy(loop.backend._env.road))  # the benchmark alone reaches in
            if loop.advance(policy.act(loop.observe(policy.needs_privileged))):
                break
    loop.close()
    return states


def yields(road) -> list:
    return [(getattr(v, "is_yielding", False), getattr(v, "target_speed", None)) for v in road.vehicles]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    states = record_states(args.episodes)
    rules = {"highway-env (reference)": RegulatedRoad.enforce_road_rules, "ours": type(states[0]).enforce_road_rules}
    totals = dict.fromkeys(rules, 0.0)
    for _ in range(args.repeats):
        for name, rule in rules.items():
            roads = [copy.deepcopy(road) for road in states]  # fresh, untimed: a rule mutates them
            t = time.perf_counter()
            for road in roads:
                rule(road)
            totals[name] += time.perf_counter() - t
            if name == "ours":
                reference = [copy.deepcopy(road) for road in states]
                for road in reference:
                    RegulatedRoad.enforce_road_rules(road)
                assert [yields(r) for r in roads] == [yields(r) for r in reference], "the rules disagree"
    cars = sum(len(road.vehicles) for road in states) / len(states)
    calls = len(states) * args.repeats
    for name, total in totals.items():
        print(f"{name:24s} {total / calls * 1e3:7.3f} ms per call")
    ref, ours = totals.values()
    print(f"{len(states)} states, {cars:.1f} cars on average; speed-up {ref / ours:.1f}x, same yields")


if __name__ == "__main__":
    main()
