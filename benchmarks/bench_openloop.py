"""Vectorised open-loop scorer against a straightforward per-sample loop (the reference).

Both score the same synthetic targets (the size of the SPD val split: ~660 samples at 2 Hz
from ~3,300 cooperative frames at 10 Hz) and must agree; prints samples/s and the ratio
(target >= 10x).

    python benchmarks/bench_openloop.py [--samples 660]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from map_sim.metrics.open_loop import (
    FOOTPRINT_COLS,
    FOOTPRINT_ROWS,
    OCC_SIZE,
    REPORT_STEPS,
    OpenLoopTargets,
    score_open_loop,
)


def synthetic_targets(n: int, seed: int = 0) -> tuple[OpenLoopTargets, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(1, 11) * 0.5
    speed = rng.uniform(0, 12, n)
    gt = np.stack([speed[:, None] * t, rng.normal(0, 0.2, (n, 10)).cumsum(1)], -1)
    occ = np.zeros((n, 10, OCC_SIZE, OCC_SIZE), dtype=bool)
    for _ in range(8):  # a few cars per sample
        r, c = rng.integers(0, OCC_SIZE - 10, (2, n))
        for i in range(n):
            occ[i, :, r[i] : r[i] + 4, c[i] : c[i] + 10] = True
    drivable = np.zeros((n, OCC_SIZE, OCC_SIZE), dtype=bool)
    drivable[:, 80:120, :] = True
    pred = gt + rng.normal(0, 1.0, gt.shape)
    return OpenLoopTargets(gt, np.ones((n, 10)), occ, drivable), pred


def loop_reference(pred: np.ndarray, targets: OpenLoopTargets) -> dict:
    """The same rules, one sample and one step at a time."""
    n = len(targets)
    l2, col, off = np.zeros(10), np.zeros(10), np.zeros(10)

    def hits(grid, p):
        r0, c0 = FOOTPRINT_ROWS[0] + int(np.floor(2 * p[1])), FOOTPRINT_COLS[0] + int(np.floor(2 * p[0]))
        rows = np.clip(np.arange(r0, r0 + 4), 0, OCC_SIZE - 1)
        cols = np.clip(np.arange(c0, c0 + 8), 0, OCC_SIZE - 1)
        return bool(grid[np.ix_(rows, cols)].any())

    for i in range(n):
        for k in range(10):
            l2[k] += np.sqrt(((pred[i, k] - targets.gt[i, k]) ** 2).sum() * targets.mask[i, k])
            if not hits(targets.occupancy[i, k], targets.gt[i, k]) and hits(targets.occupancy[i, k], pred[i, k]):
                col[k] += 1
            und = ~targets.drivable[i]
            if not hits(und, targets.gt[i, k]) and hits(und, pred[i, k]):
                off[k] += 1
    return {"l2": l2 / n, "col": col / n * 100, "off": off / n * 100}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=660)
    args = parser.parse_args()
    targets, pred = synthetic_targets(args.samples)
    t0 = time.perf_counter()
    fast = score_open_loop(pred, targets)
    t1 = time.perf_counter()
    slow = loop_reference(pred, targets)
    t2 = time.perf_counter()
    assert np.allclose(fast["per_step"]["l2"], slow["l2"]) and np.allclose(fast["per_step"]["collision_rate"], slow["col"])
    assert np.allclose(fast["per_step"]["offroad_rate"], slow["off"])
    v, r = args.samples / (t1 - t0), args.samples / (t2 - t1)
    print(f"{args.samples} samples; results agree (L2 avg {np.mean([slow['l2'][k] for k in REPORT_STEPS]):.3f} m)")
    print(f"vectorised scorer:   {v:10.0f} samples/s ({(t1 - t0) * 1e3:.0f} ms)")
    print(f"per-sample loop:     {r:10.0f} samples/s ({(t2 - t1) * 1e3:.0f} ms)")
    print(f"ratio:               {v / r:10.1f}x  (target >= 10x)")


if __name__ == "__main__":
    main()
