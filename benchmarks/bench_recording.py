"""Rerun recording overhead per simulator step, against the same episodes run unrecorded.

Runs the expert on intersection-v1 for a few seeds twice, once plain (the reference) and once
with a RerunSink writing .rrd files, and prints the extra time per simulator step and the ratio.

    python benchmarks/bench_recording.py [--episodes 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from map_sim.policy import make_policy
from map_sim.record.rerun import RerunSink
from map_sim.rollout import ClosedLoop, run_episode
from map_sim.scenarios import get_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3)
    args = parser.parse_args()
    spec = get_scenario("intersection")
    loop = ClosedLoop(spec)
    plain = recorded = 0.0
    steps = 0
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.episodes):
            t = time.perf_counter()
            log = run_episode(spec, make_policy("expert"), seed, loop=loop)
            plain += time.perf_counter() - t
            steps += len(log.frames) - 1
            t = time.perf_counter()
            run_episode(spec, make_policy("expert"), seed, loop=loop, sinks=(RerunSink(Path(tmp)),))
            recorded += time.perf_counter() - t
    print(f"{args.episodes} expert episodes, {steps} simulator steps")
    print(f"unrecorded: {plain / steps * 1e3:6.2f} ms/step")
    print(f"recorded:   {recorded / steps * 1e3:6.2f} ms/step (+{(recorded - plain) / steps * 1e3:.2f} ms, x{recorded / plain:.2f})")


if __name__ == "__main__":
    main()
