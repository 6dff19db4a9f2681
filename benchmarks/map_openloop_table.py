"""Open-loop validation table of trained MAP checkpoints (the numbers in the model card).

Reads the training history stored in each checkpoint's metadata (validation on held-out
expert episodes: the seeds with seed % 10 == 9) and prints a markdown table.

    python benchmarks/map_openloop_table.py [CKPT ...]   # default: the shipped checkpoints
"""

from __future__ import annotations

import argparse
from pathlib import Path

from policies.map.checkpoint import read_metadata
from policies.map.policy import CHECKPOINTS, shipped_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="*", type=Path)
    args = parser.parse_args()
    paths = args.checkpoints or [shipped_checkpoint(f) for f in CHECKPOINTS if shipped_checkpoint(f).exists()]
    print("| checkpoint | fusion | epochs | train time (min) | val samples | L2 1 s | L2 2 s | L2 3 s | L2 4 s | L2 5 s | L2 avg | map mIoU |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for path in paths:
        cfg, info = read_metadata(path)
        last = info["history"][-1]
        l2 = last["l2_at_s"]
        print(
            f"| {path.name} | {cfg.fusion} | {last['epoch']} | {last['elapsed_s'] / 60:.1f} | {last['samples']} | "
            + " | ".join(f"{l2[k]:.2f}" for k in ("1.0", "2.0", "3.0", "4.0", "5.0"))
            + f" | {last['l2_avg_m']:.2f} | {last['map_miou']:.3f} |"
        )


if __name__ == "__main__":
    main()
