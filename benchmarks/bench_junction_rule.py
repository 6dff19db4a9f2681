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

from highway_env.road.regulation import RegulatedRoad

from map_sim.policy import make_policy
from map_sim.rollout import ClosedLoop
from map_sim.scenarios import get_scenario
from speedup import each, interleaved_totals, print_speedup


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

    def on_fresh_copies(rule):  # untimed: a rule mutates the roads
        roads = [copy.deepcopy(road) for road in states]
        return each(rule, [(road,) for road in roads])

    totals = interleaved_totals({name: lambda rule=rule: on_fresh_copies(rule) for name, rule in rules.items()}, args.repeats)
    ours, reference = ([copy.deepcopy(road) for road in states] for _ in range(2))
    for road, other in zip(ours, reference):
        rules["ours"](road)
        RegulatedRoad.enforce_road_rules(other)
    assert [yields(r) for r in ours] == [yields(r) for r in reference], "the rules disagree"
    cars = sum(len(road.vehicles) for road in states) / len(states)
    print_speedup(totals, len(states) * args.repeats, f"{len(states)} states, {cars:.1f} cars on average, same yields")

if __name__ == "__main__":
    main()
