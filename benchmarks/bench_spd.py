"""Open-loop DAIR-V2X-SPD scoring end to end (read + planning targets + score) on a tree the
size of the SPD val split, in one process.

The tree is exported once from `intersection-v1` episodes (``map-sim export-spd``) into
``--root`` for about ``--frames`` cooperative frames (the val split has ~3,300 at 10 Hz, ~660
samples at 2 Hz); a tree already there (an earlier run's, or a real SPD root) is timed as it
is. Each stage is timed (best of ``--repeat``), and reading is set against its floor,
``json.loads`` of every file the tree holds.
Target (issue 15): end to end < 2 s.

    python benchmarks/bench_spd.py [--root runs/bench-spd] [--frames 3300] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from map_sim.dair.export import export_spd
from map_sim.dair.reader import read_spd
from map_sim.dair.targets import planning_targets
from map_sim.metrics.open_loop import score_open_loop

FRAMES_PER_EPISODE = 179  # an exported intersection-v1 episode's frames, on average (seeds 0-14)


def ensure_tree(root: Path, frames: int) -> None:
    """Export enough episodes into ``root`` for about ``frames`` frames, unless it holds a tree."""
    if (root / "cooperative" / "data_info.json").exists():
        return  # kept from an earlier run (or a real SPD tree): timed as it is
    episodes = int(np.ceil(frames / FRAMES_PER_EPISODE))
    print(f"exporting {episodes} intersection-v1 episodes into {root} (once) ...")
    export_spd("intersection-v1", episodes, 0, root)


def best_of(repeat: int, fn):
    """(smallest wall time in s over ``repeat`` calls, the last call's result)."""
    times, result = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return min(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=Path("runs/bench-spd"))
    parser.add_argument("--frames", type=int, default=3300)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    ensure_tree(args.root, args.frames)
    files = sorted(args.root.rglob("*.json"))
    t_json, _ = best_of(args.repeat, lambda: [json.loads(p.read_text()) for p in files])
    t_read, replays = best_of(args.repeat, lambda: read_spd(args.root))
    t_targets, (infos, targets) = best_of(args.repeat, lambda: planning_targets(replays))
    pred = targets.gt + np.random.default_rng(0).normal(0.0, 1.0, targets.gt.shape)  # any plan will do
    t_score, _ = best_of(args.repeat, lambda: score_open_loop(pred, targets))
    n_frames = sum(len(f) for f in replays.frames.values())
    total = t_read + t_targets + t_score
    print(f"{args.root}: {n_frames} frames, {len(infos)} samples, {len(files)} JSON files")
    print(f"read_spd          {t_read:7.2f} s  ({t_read / t_json:.1f}x json.loads of every file: {t_json:.2f} s)")
    print(f"planning_targets  {t_targets:7.2f} s  ({t_targets / len(infos) * 1e3:.1f} ms/sample)")
    print(f"score_open_loop   {t_score:7.2f} s")
    print(f"end to end        {total:7.2f} s  (target < 2 s)")


if __name__ == "__main__":
    main()
