"""Open-loop validation table of trained MAP checkpoints (the numbers in the model card).

Reads the last validation record stored in each checkpoint's metadata (its own training
data's held-out episodes: the seeds with seed % 10 == 9) and prints a markdown table. With
``--data DIR`` every checkpoint is evaluated afresh on DIR's validation episodes instead, so
checkpoints trained on different data are compared on the same held-out expert episodes.

    python benchmarks/map_openloop_table.py [--data DIR] [CKPT ...]   # default: the shipped checkpoints
"""

from __future__ import annotations

import argparse
from pathlib import Path

from policies.map.checkpoint import read_metadata
from policies.map.policy import shipped_checkpoint



def shipped_heads() -> list[str]:
    """Every registered policy that ships weights (a ``shipped_file``)."""
    from map_sim.policy import GROUP, policy_names
    from map_sim.registry import load_entry_point

    return [name for name in policy_names() if getattr(load_entry_point(GROUP, name), "shipped_file", None)]

def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="*", type=Path)
    parser.add_argument("--data", type=Path, help="evaluate on this collected directory's validation split")
    args = parser.parse_args()
    val = None
    if args.data:
        from map_sim.dataset import SampleSet

        val = SampleSet.open(args.data, "val")
    paths = args.checkpoints or [shipped_checkpoint(p) for p in shipped_heads()]
    print("| checkpoint | fusion | epochs | train time (min) | val samples | L2 1 s | L2 2 s | L2 3 s | L2 4 s | L2 5 s | L2 avg | map mIoU |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for path in paths:
        cfg, info = read_metadata(path)
        last = info["history"][-1]
        if val is not None:
            from policies.map.checkpoint import load_checkpoint
            from policies.map.train import evaluate

            last = {**last, **evaluate(load_checkpoint(path)[0], val)}
        l2 = last["l2_at_s"]
        print(
            f"| {path.name} | {cfg.fusion} | {last['epoch']} | {last['elapsed_s'] / 60:.1f} | {last['samples']} | "
            + " | ".join(f"{l2[k]:.2f}" for k in ("1.0", "2.0", "3.0", "4.0", "5.0"))
            + f" | {last['l2_avg_m']:.2f} | {last['map_miou']:.3f} |"
        )


if __name__ == "__main__":
    main()
