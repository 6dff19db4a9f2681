"""What one study episode costs here, per family and policy: the figures ``map-sim study
--phase plan`` estimates a suite's evaluation phase from (``map_sim/study/budget.py``).

Times ``--episodes`` dev episodes of each family for the shipped ``map`` (a small-config BEV
head: every learned row of the study costs about this), constant velocity and the expert, one
process, one torch thread (as an executor worker runs), and the open-loop scoring of the same
number of exported expert episodes by ``map`` (per sequence), once with each map's world
raster still to build (cold) and once more with it cached, as every later row of a study
finds it (warm). Dev episodes only: timing is not
a result, but test episodes are for the one reported run.

    python benchmarks/study_episode_cost.py [--episodes 10] [--families intersection-v2,...]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from map_sim.bench import BenchRun, run_bench
from map_sim.dair.export import export_spd
from map_sim.dair.side_by_side import open_loop_result
from map_sim.runs import PolicyRecipe
from map_sim.runs.executors import LocalExecutor
from map_sim.scenarios import get_scenario

FAMILIES = ("intersection-v2", "roundabout-v2", "sumo-intersection-v1")
POLICIES = ("map", "constant-velocity", "expert")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--families", default=",".join(FAMILIES))
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        for family in args.families.split(","):
            first = get_scenario(family).split("dev").first_seed
            row, executor = [], LocalExecutor()  # one, as a worker: libsumo allows one simulation per process
            for policy in POLICIES:
                t = time.perf_counter()
                run_bench(family, [BenchRun(PolicyRecipe.of(policy), Path(tmp) / family / policy)], args.episodes, first,
                          executor, split="dev", trace_planner=True)
                row.append(f"{policy} {(time.perf_counter() - t) / args.episodes:5.2f}")
            spd = Path(tmp) / family / "spd"
            info = export_spd(family, args.episodes, first, spd, executor=executor)
            executor.close()
            for kind in ("cold", "warm"):  # the first pass builds each map's world raster; the study's later rows reuse it
                t = time.perf_counter()
                open_loop_result(spd, info["sequences"], "map")
                row.append(f"open loop (map, {kind}) {(time.perf_counter() - t) / args.episodes:5.2f}")
            print(f"{family:22s} s per episode: " + ", ".join(row), flush=True)


if __name__ == "__main__":
    main()
