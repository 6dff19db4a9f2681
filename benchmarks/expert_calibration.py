"""Is the expert good enough to calibrate against? Its success, at-fault collision and
time-out (or red-light) rates on a split of every generated family, against the protocol's targets.

    python benchmarks/expert_calibration.py [--split test] [--episodes 200] [--workers 2] [--families F ...]

Targets: on highway-env (issue 13, ``../shared/spec/benchmark-protocol.md``) success >= 95 %,
at-fault collisions <= 1 %, time-outs <= 2 %; on SUMO's signalised junctions (issue 14)
success >= 90 %, at-fault collisions <= 2 %, no red-light entry. Episodes go to ``runs/expert-calibration/SCENARIO/SPLIT``
(resumable: a rerun only runs what is missing) and the table to stdout; each failure is listed
with its map, command and how it ended, for diagnosis on ``dev`` (never tune on ``test``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from map_sim.bench import BenchRun, run_bench
from map_sim.runs import PolicyRecipe, make_executor

HIGHWAY = {"success_rate": (">=", 0.95), "at_fault_collision_rate": ("<=", 0.01), "timeout_rate": ("<=", 0.02)}
SUMO = {"success_rate": (">=", 0.90), "at_fault_collision_rate": ("<=", 0.02), "red_light_rate": ("<=", 0.0)}
TARGETS = {"intersection-v2": HIGHWAY, "roundabout-v2": HIGHWAY, "sumo-intersection-v1": SUMO}
FAMILIES = tuple(TARGETS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="test")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/expert-calibration"))
    parser.add_argument("--families", nargs="+", choices=FAMILIES, default=list(FAMILIES))
    args = parser.parse_args()
    executor = make_executor("process" if args.workers > 1 else "local", args.workers)
    try:
        for scenario in args.families:
            run = BenchRun(PolicyRecipe("expert"), args.out / scenario / args.split)
            summary = run_bench(scenario, [run], args.episodes, None, executor, split=args.split)["expert"]
            records = [json.loads(line) for line in (run.out_dir / "episodes.jsonl").read_text().splitlines()]
            n = summary["completed"]
            rates = {name: summary["metrics"][name]["mean"] for name in ("success_rate", "at_fault_collision_rate")}
            rates["timeout_rate"] = summary["terminations"].get("time_limit", 0) / n
            if "red_light_rate" in summary["metrics"]:
                rates["red_light_rate"] = summary["metrics"]["red_light_rate"]["mean"]
            print(f"{scenario}, {args.split} split, {n} episodes from seed {summary['seed']}:")
            for name, value in rates.items():
                if name not in TARGETS[scenario]:
                    print(f"  {name:24s} {value:6.3f}")
                    continue
                op, target = TARGETS[scenario][name]
                ok = value >= target if op == ">=" else value <= target
                print(f"  {name:24s} {value:6.3f}  target {op} {target:.2f}  {'met' if ok else 'MISSED'}")
            print(f"  terminations: {summary['terminations']}")
            for r in records:
                if r["termination"] != "route_end" or r["metrics"].get("collision"):
                    kinds = ", ".join(f"{c['kind']}{' (at fault)' if c['at_fault'] else ''}" for c in r["contacts"])
                    print(f"    seed {r['seed']} map {r['map_id']} {r['route_command']}: {r['termination']} at "
                          f"{r['sim_time_s']:.1f} s {kinds}")
    finally:
        executor.close()


if __name__ == "__main__":
    main()
