"""Episodes per hour of the shipped MAP on ``intersection``, by executor, workers and threads.

    python benchmarks/bench_executors.py [--episodes 24] [--seed 0]

Runs the same jobs (seeds seed … seed+N-1, shipped ``map``) on: the local executor with 1 and
2 torch threads, the process pool and Ray with 1 and 2 workers (1 thread each), all in this one process, and prints episodes per hour, the speed-up
of each against the local 1-worker reference, and each executor's start-up time (spawning
workers, importing, loading the planner: the time to the first outcome minus that episode's
own wall time). It also checks that every configuration produced the same episodes.
"""

from __future__ import annotations

import argparse
import time

from map_sim.runs import EpisodeJob, PolicyRecipe, make_executor, run_jobs

TIMING = ("plan_latency_ms", "plan_latency_p95_ms", "plan_over_budget")


def measure(kind: str, workers: int, threads: int, jobs: list[EpisodeJob]) -> dict:
    start = time.perf_counter()
    executor = make_executor(kind, workers, threads=threads)
    first = startup = None
    records = []
    try:
        for outcome in run_jobs(jobs, executor):
            if first is None:
                first = time.perf_counter()
                startup = first - start - outcome.wall_s  # until the first episode could start
            assert outcome.ok, outcome.failure
            records.append({k: v for k, v in outcome.record.items() if k != "metrics"}
                           | {"metrics": {k: v for k, v in outcome.record["metrics"].items() if k not in TIMING}})
    finally:
        executor.close()
    end = time.perf_counter()
    # Steady state: episodes after the first outcome, over the time after it (start-up excluded).
    steady = (len(jobs) - 1) / (end - first) * 3600
    return {"kind": kind, "workers": workers, "threads": threads, "total_s": end - start,
            "startup_s": startup,
            "per_hour": len(jobs) / (end - start) * 3600, "steady_per_hour": steady, "records": records}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    jobs = [EpisodeJob("intersection-v1", s, PolicyRecipe("map")) for s in range(args.seed, args.seed + args.episodes)]
    runs = [("local", 1, 1), ("local", 1, 2), ("process", 1, 1), ("process", 2, 1), ("ray", 1, 1), ("ray", 2, 1)]
    results = [measure(kind, workers, threads, jobs) for kind, workers, threads in runs]
    reference = results[0]
    print(f"{args.episodes} MAP episodes of intersection-v1 (seeds {args.seed}-{args.seed + args.episodes - 1})")
    print(f"{'executor':>8} {'workers':>7} {'threads':>7} {'total s':>8} {'start-up s':>10} {'eps/h':>7} "
          f"{'steady eps/h':>12} {'x local-1':>9}")
    for r in results:
        print(f"{r['kind']:>8} {r['workers']:>7} {r['threads']:>7} {r['total_s']:>8.1f} {r['startup_s']:>10.1f} "
              f"{r['per_hour']:>7.0f} {r['steady_per_hour']:>12.0f} {r['steady_per_hour'] / reference['steady_per_hour']:>9.2f}")
    one = [r for r in results if r["threads"] == 1]
    same = all(r["records"] == reference["records"] for r in one)
    print(f"identical episodes across the one-thread configurations ({len(one)}): {same}")
    two = [r for r in results if r["threads"] == 2]
    print(f"identical episodes between two threads and one: {all(r['records'] == reference['records'] for r in two)}")


if __name__ == "__main__":
    main()
