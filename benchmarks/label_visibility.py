"""How often the expert's DAgger label rests on road users the learner cannot see.

    python benchmarks/label_visibility.py [--scenario intersection-v2] [--split dev] [--episodes 40]
        [--policy map] [--checkpoint FILE]

A learned head drives; at each of its planner calls the expert labels the state twice: as in
DAgger collection (every agent in the world) and seeing only the agents the ego's perception
shows it (the BEV's range and occlusion, ``ObservationBuilder.seen_agents``). A label whose
go / stay decision (the plan advancing >= 5 m in its 5 s or not) differs between the two rests
on agents out of the learner's sight: no imitation of the BEV can learn it, and an L2 head
averages such go and stay labels at look-alike states into a creep. Printed for all calls and
for the calls under 1 m/s (the stalls). Runs on one process; use ``dev`` episodes for diagnosis.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from map_sim.observe.builder import ObservationBuilder
from map_sim.policy import make_policy
from map_sim.rollout import ClosedLoop, RunConfig, run_episode
from map_sim.scenarios import get_scenario
from map_sim.sinks import EpisodeSink
from policies.baselines.expert import ExpertPolicy

GO_M = 5.0  # a plan advancing at least this in its 5 s goes
SLOW_M_S = 1.0


class TwoLabels(EpisodeSink):
    """Labels each observation with the expert seeing everything and seeing what the ego sees:
    rows of (ego speed m/s, advance of the full label m, advance of the seen-only label m)."""

    needs_privileged = True

    def __init__(self, builder: ObservationBuilder) -> None:
        self.builder = builder
        self.full, self.seen = ExpertPolicy(), ExpertPolicy()
        self.rows: list[tuple[float, float, float]] = []

    def on_reset(self, context, world) -> None:
        self.full.reset(context.seed)
        self.seen.reset(context.seed)

    def on_observation(self, observation) -> None:
        world = observation.privileged.world
        agents = world.agents
        seen = self.builder.seen_agents(world.ego, agents)
        blind = replace(observation, privileged=replace(
            observation.privileged, world=replace(world, agents=replace(agents, valid=agents.valid & seen))))
        advance = [float(np.linalg.norm(p.act(o).waypoints[-1])) for p, o in ((self.full, observation), (self.seen, blind))]
        self.rows.append((world.ego.speed, *advance))


def report(rows: np.ndarray, label: str) -> None:
    full_go, seen_go = rows[:, 1] >= GO_M, rows[:, 2] >= GO_M
    n = len(rows)
    print(f"{label}: {n} calls; full expert goes in {full_go.mean():.0%}, seeing only what the ego sees in "
          f"{seen_go.mean():.0%}; they disagree in {(full_go != seen_go).mean():.0%} "
          f"(full stays, seen-only goes: {(~full_go & seen_go).sum()}; full goes, seen-only stays: {(full_go & ~seen_go).sum()})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="intersection-v2")
    parser.add_argument("--split", default="dev")
    parser.add_argument("--seed", type=int, default=None, help="first seed (default: the split's first)")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--policy", default="map")
    parser.add_argument("--checkpoint", default=None)
    args = parser.parse_args()

    spec = get_scenario(args.scenario)
    config = RunConfig()
    policy = make_policy(args.policy, args.checkpoint)
    loop = ClosedLoop(spec, config)
    sink = TwoLabels(ObservationBuilder(config.observation))
    try:
        for seed in spec.split_seeds(args.split, args.seed, args.episodes):
            run_episode(spec, policy, seed, config, loop, (sink,))
    finally:
        loop.close()
    rows = np.array(sink.rows)
    print(f"{args.policy} driving {args.episodes} {args.split} episodes of {args.scenario} from seed "
          f"{spec.split_seeds(args.split, args.seed, 1)[0]}:")
    report(rows, "all calls")
    report(rows[rows[:, 0] < SLOW_M_S], f"calls under {SLOW_M_S:g} m/s")


if __name__ == "__main__":
    main()
