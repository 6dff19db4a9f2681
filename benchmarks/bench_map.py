"""MAP inference latency (small and paper configs, batch 1, 8 and 32) and training throughput.

Latency is the wall time of one ``MapNet.plan`` call (inference, torch CPU threads as given), p50
and p95 over repeated calls on random BEV rasters; the paper config (folded attention, frame
by frame) against itself with torch's attention on whole batches as the reference; throughput is training samples per second (forward,
all losses, backward, optimiser step) at batch 32, with MapNet's channels-last conv weights against
the contiguous layout as the reference, in one process.

    python benchmarks/bench_map.py [--threads 2] [--repeats 30]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from policies.map.config import LossWeights, get_config
from policies.map.losses import total_loss
from policies.map.model import MapNet


def random_batch(batch: int, size: int = 200) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    t = torch.arange(1, 11).float() * 0.5
    return {
        "bev": (torch.rand(batch, 5, size, size, generator=g) > 0.9).float(),
        "ego_status": torch.randn(batch, 5, generator=g),
        "command": torch.randint(0, 3, (batch,), generator=g),
        "future_xy": torch.stack([5 * t, 0 * t], -1).expand(batch, 10, 2).clone(),
        "future_yaw": torch.zeros(batch, 10),
        "future_valid": torch.ones(batch, 10, dtype=torch.bool),
        "obstacles": torch.tensor([20.0, 3.0, 0.0, 5.0, 2.0]).expand(batch, 10, 16, 5).clone(),
        "obstacles_valid": torch.ones(batch, 10, 16, dtype=torch.bool),
        "masks": (torch.rand(batch, 4, size, size, generator=g) > 0.5).to(torch.uint8),
    }


def latency(model: MapNet, batch: int, repeats: int) -> tuple[float, float]:
    b = random_batch(batch)
    model.plan(b["bev"], b["ego_status"], b["command"])  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        model.plan(b["bev"], b["ego_status"], b["command"])
        times.append(time.perf_counter() - t)
    return float(np.percentile(times, 50) * 1e3), float(np.percentile(times, 95) * 1e3)


def chunked(model: MapNet, batch: int = 32, chunks: tuple[int, ...] = (1, 2, 4, 32), rounds: int = 3) -> dict[int, float]:
    """Median ms per frame of one batch run in forward passes of each chunk size, the sizes
    interleaved round by round so that a drift of the machine's speed hits them alike."""
    b = random_batch(batch)
    times: dict[int, list[float]] = {c: [] for c in chunks}
    with torch.no_grad():
        for c in chunks:  # warm-up: oneDNN prepares its kernels per input shape
            model(b["bev"][:c], b["ego_status"][:c], b["command"][:c])
        for _ in range(rounds):
            for c in chunks:
                t = time.perf_counter()
                for k in range(0, batch, c):
                    model(b["bev"][k : k + c], b["ego_status"][k : k + c], b["command"][k : k + c])
                times[c].append((time.perf_counter() - t) / batch)
    return {c: float(np.median(v) * 1e3) for c, v in times.items()}


def training_rate(model: MapNet, batch: int, steps: int, warmup: int = 2) -> float:
    b = random_batch(batch)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    model.train()

    def step() -> None:
        loss = total_loss(model(b["bev"], b["ego_status"], b["command"]), b, LossWeights(), 0.512)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    for _ in range(warmup):  # untimed: the first steps allocate and pick kernels
        step()
    t = time.perf_counter()
    for _ in range(steps):
        step()
    return batch * steps / (time.perf_counter() - t)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} CPU threads")
    paper = get_config("paper")
    configs = {  # the paper config as it was is the reference: torch's attention, whole batches
        "small": get_config("small"),
        "paper": paper,
        "paper, whole batches": dataclasses.replace(paper, inference_batch=256),
        "paper, unfolded attention, whole batches (reference)": dataclasses.replace(
            paper, folded_attention=False, inference_batch=256
        ),
    }
    for name, cfg in configs.items():
        torch.manual_seed(0)
        model = MapNet(cfg).eval()
        params = sum(p.numel() for p in model.parameters())
        for batch in (1, 8, 32):
            reps = args.repeats if cfg.name == "small" or batch == 1 else max(3, args.repeats // 10)
            p50, p95 = latency(model, batch, reps)
            print(f"{name} ({params / 1e6:.2f} M params) batch {batch:2d}: p50 {p50:8.1f} ms  p95 {p95:8.1f} ms  "
                  f"({p50 / batch:.1f} ms/frame)")
    torch.manual_seed(0)
    per_frame = chunked(MapNet(paper).eval())
    print("paper, a batch of 32 in forward passes of " + ", ".join(f"{c}: {t:.1f}" for c, t in per_frame.items())
          + " ms/frame (interleaved)")
    rates = {}
    for layout in (torch.contiguous_format, torch.channels_last):  # reference first, then MapNet's own
        torch.manual_seed(0)
        rates[layout] = training_rate(MapNet(get_config("small")).to(memory_format=layout), 32, 10)
    print(f"small training: {rates[torch.channels_last]:.1f} samples/s at batch 32 (channels-last conv weights, "
          f"{rates[torch.channels_last] / rates[torch.contiguous_format]:.2f}x the contiguous-layout reference)")


if __name__ == "__main__":
    main()
