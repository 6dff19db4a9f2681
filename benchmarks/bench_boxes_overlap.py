"""The box-overlap test with its bounding-circle prefilter against the plain separating-axis test.

Records the arguments of every ``boxes_overlap`` call the expert makes in a few ``dev``
episodes of ``intersection-v2`` (its conflict check: every candidate profile's ego box at every
check step against every predicted agent box), then times ``geometry.boxes_overlap`` (circles
first, the full test on the pairs whose circles meet) against the reference,
``geometry.separating_axis_overlap`` on every pair, on the same arguments, interleaved, and
checks that they give the same answers.

    python benchmarks/bench_boxes_overlap.py [--episodes 4] [--repeats 3]
"""

from __future__ import annotations

import argparse

import numpy as np

import policies.baselines.expert as expert_module
from map_sim.geometry import boxes_overlap, separating_axis_overlap
from map_sim.policy import make_policy
from map_sim.rollout import ClosedLoop
from map_sim.scenarios import get_scenario
from speedup import each, interleaved_totals, print_speedup


def record_calls(episodes: int) -> list[tuple[np.ndarray, np.ndarray]]:
    calls = []

    def recording(a, b):
        calls.append((np.array(a), np.array(b)))
        return boxes_overlap(a, b)

    loop, policy = ClosedLoop(get_scenario("intersection-v2")), make_policy("expert")
    expert_module.boxes_overlap = recording  # the benchmark alone reaches in
    try:
        for seed in range(100000, 100000 + episodes):  # dev seeds
            loop.reset(seed)
            policy.reset(seed)
            while not loop.advance(policy.act(loop.observe(policy.needs_privileged))):
                pass
    finally:
        expert_module.boxes_overlap = boxes_overlap
        loop.close()
    return calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    calls = record_calls(args.episodes)
    totals = interleaved_totals({
        "separating axis on every pair (reference)": lambda: each(separating_axis_overlap, calls),
        "circles first": lambda: each(boxes_overlap, calls),
    }, args.repeats)
    for a, b in calls:
        assert (boxes_overlap(a, b) == separating_axis_overlap(a, b)).all(), "the tests disagree"
    pairs = np.mean([np.prod(np.broadcast_shapes(a.shape[:-2], b.shape[:-2])) for a, b in calls])
    print_speedup(totals, len(calls) * args.repeats, f"{len(calls)} calls, {pairs:,.0f} box pairs each on average, same answers")


if __name__ == "__main__":
    main()
