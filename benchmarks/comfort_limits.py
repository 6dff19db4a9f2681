"""Which of nuPlan's comfort limits a policy's episodes break, limit by limit.

    python benchmarks/comfort_limits.py [--scenario intersection-v2] [--split dev] [--episodes 20] [--policy expert]

``comfort_ok`` (``map_sim/metrics/closed_loop.py``) is 1 only if every smoothed ego derivative
stays inside every limit for the whole episode; this prints, for each limit, in how many
episodes it was broken and the extreme value reached, so a low comfort rate can be traced to
its cause. Runs on one process; use ``dev`` episodes for diagnosis.
"""

from __future__ import annotations

import argparse

import numpy as np

from map_sim.metrics.closed_loop import COMFORT_LIMITS
from map_sim.metrics.facts import EpisodeFacts
from map_sim.policy import make_policy
from map_sim.rollout import ClosedLoop, RunConfig, run_episode
from map_sim.scenarios import get_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="intersection-v2")
    parser.add_argument("--split", default="dev")
    parser.add_argument("--seed", type=int, default=None, help="first seed (default: the split's first)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--policy", default="expert")
    args = parser.parse_args()

    spec = get_scenario(args.scenario)
    seeds = spec.split_seeds(args.split, args.seed, args.episodes)
    policy = make_policy(args.policy)
    loop = ClosedLoop(spec, RunConfig())
    broken = {name: 0 for name in COMFORT_LIMITS}
    extreme = {name: 0.0 for name in COMFORT_LIMITS}
    comfortable = 0
    try:
        for seed in seeds:
            kinematics = EpisodeFacts(run_episode(spec, policy, seed, loop=loop)).kinematics
            ok = True
            for name, (lo, hi) in COMFORT_LIMITS.items():
                values = kinematics[name]
                if len(values) and ((values < lo) | (values > hi)).any():
                    broken[name] += 1
                    ok = False
                if len(values):
                    worst = values[np.argmax(np.abs(values))]
                    extreme[name] = worst if abs(worst) > abs(extreme[name]) else extreme[name]
            comfortable += ok
    finally:
        loop.close()
    print(f"{args.policy} on {args.scenario} {args.split}, {len(seeds)} episodes from seed {seeds[0]}: "
          f"{comfortable} inside every limit")
    for name, (lo, hi) in COMFORT_LIMITS.items():
        print(f"  {name:10s} [{lo:6.2f}, {hi:5.2f}]  broken in {broken[name]:3d}  extreme {extreme[name]:7.2f}")


if __name__ == "__main__":
    main()
