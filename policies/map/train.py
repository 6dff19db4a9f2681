"""Training MAP on collected expert samples (``map-sim train``).

Seeded, resumable from the checkpoint it writes after every epoch, validation L2 and map IoU
reported per epoch. Reached from the CLI through the ``map_sim.trainers`` entry point.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from map_sim.dataset import SampleSet, test_split_datasets
from map_sim.devices import torch_device
from policies.map.checkpoint import load_checkpoint, load_training_state, save_checkpoint, save_training_state
from policies.map.config import COLLISION_LOSSES, MASK_TARGETS, PLAN_HEADS, get_config
from policies.map.losses import map_targets, occupied_cells, total_loss
from policies.map.model import MapNet

TENSOR_FIELDS = ("ego_status", "future_xy", "future_yaw", "obstacles")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    epochs: int = 12
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    threads: int = 2
    device: str = "cpu"  # a torch device ("cuda", "cuda:1"): where the network trains; the data stays on the CPU
    grad_clip: float = 1.0
    shift_px: int = 0  # lateral shift augmentation: up to this many BEV cells either way
    shift_probability: float = 0.5
    speed_dropout: float = 0.0  # per training sample, the chance its ego speed and acceleration read 0
    speed_dropout_below: float = math.inf  # only samples slower than this (m/s) are dropped
    speed_noise: float = 0.0  # m/s: std of Gaussian noise on each training sample's ego speed, drawn per draw
    oversample_starts: int = 1  # each start sample (start_samples) is drawn this many times an epoch
    start_below: float = 1.0  # m/s: a start sample is slower than this
    collision_loss: str = "single"  # a COLLISION_LOSSES key: the objective's collision terms
    gaussian_nll: float = 0.0  # weight of the decoder's Gaussian NLL (0: σ and ρ unsupervised)
    plan_head: str = "gaussian"  # a config.PLAN_HEADS key: "mean" predicts μ alone (no σ, ρ)
    mask_targets: str = "area"  # a config.MASK_TARGETS key: how the map masks are supervised
    drop_channels: str = ""  # comma-separated BEV channel names (meta.json) the network never sees


def _names(data: Path | list[Path]) -> str:
    return ", ".join(str(d) for d in data) if isinstance(data, (list, tuple)) else str(data)


def learning_rate(peak: float, step: int, total: int, warmup: float = 0.05) -> float:
    """Linear warm-up over the first 5 % of steps, then cosine decay to zero."""
    w = max(1, int(warmup * total))
    if step < w:
        return peak * (step + 1) / w
    return 0.5 * peak * (1 + math.cos(math.pi * min(1.0, (step - w) / max(1, total - w))))


def shift_laterally(batch: dict[str, np.ndarray], shifts_px: np.ndarray, resolution: float) -> dict[str, np.ndarray]:
    """The batch as if each ego stood ``shifts_px`` (B,) cells to its left (negative: right),
    same heading: rasters roll along their columns (column 0 is the ego's far left; cells
    rolled in from outside are empty), and the future and the obstacles, in the ego frame,
    move by the opposite offset. The target is then the original path, reached from beside it:
    the lateral recovery that expert demonstrations, always on the path, never show."""
    out = dict(batch)
    d = (shifts_px * resolution).astype(np.float32)
    for key in ("bev", "masks"):
        arr = batch[key].copy()
        for n, k in enumerate(shifts_px):
            if k > 0:
                arr[n, ..., k:], arr[n, ..., :k] = batch[key][n, ..., :-k], 0
            elif k < 0:
                arr[n, ..., :k], arr[n, ..., k:] = batch[key][n, ..., -k:], 0
        out[key] = arr
    out["future_xy"] = batch["future_xy"].copy()
    out["future_xy"][..., 1] -= d[:, None]
    out["obstacles"] = batch["obstacles"].copy()
    out["obstacles"][..., 1] -= d[:, None, None]
    return out


SPEED_FIELDS = slice(0, 2)  # ego_status's speed and longitudinal acceleration (CanBus.vector)


def drop_speed(batch: dict[str, np.ndarray], dropped: np.ndarray) -> dict[str, np.ndarray]:
    """The batch with the speed and longitudinal acceleration of the ``dropped`` (B,) bool
    samples' ego status zeroed, their targets kept: the plan must then come from the BEV, not
    from the ego's own motion (a head that plans to keep its current speed stalls once slow)."""
    out = dict(batch)
    out["ego_status"] = batch["ego_status"].copy()
    out["ego_status"][dropped, SPEED_FIELDS] = 0.0
    return out


def speed_dropped(speed: np.ndarray, rng: np.random.Generator, chance: float, below: float) -> np.ndarray:
    """(B,) bool: which samples of ego ``speed`` (B,) m/s lose it, each slower than ``below``
    with ``chance`` (one draw per sample, whatever its speed, so the stream does not depend on it)."""
    return (rng.random(len(speed)) < chance) & (speed < below)


def noise_speed(batch: dict[str, np.ndarray], noise: np.ndarray) -> dict[str, np.ndarray]:
    """The batch with ``noise`` (B,) m/s added to each sample's ego speed, its targets kept: a
    head that reads its speed only roughly cannot plan "stay stopped" from an exact 0 (the
    inertia shortcut that stalls it), and still has the speed a turn's geometry needs."""
    out = dict(batch)
    out["ego_status"] = batch["ego_status"].copy()
    out["ego_status"][:, 0] += noise
    return out


START_GO_M = 5.0  # a plan that ends at least this far away (m, at 5 s) goes; a shorter one stays


def start_samples(speed: np.ndarray, future_xy: np.ndarray, future_valid: np.ndarray, below: float) -> np.ndarray:
    """(N,) bool: samples whose ego, slower than ``below`` m/s, is labelled to go (its 10-step
    future (N, 10, 2) m ends valid and at least START_GO_M away). Where a learner stands, the
    expert's labels say stay more often than go (README, "Where the shipped map loses its
    routes"), so an L2 head averages them into a creep; drawing these more often tips it."""
    return (speed < below) & future_valid[:, -1] & (np.linalg.norm(future_xy[:, -1], axis=-1) >= START_GO_M)


def epoch_pool(train_set: SampleSet, cfg: TrainConfig) -> np.ndarray:
    """The sample positions one epoch draws from: every sample once, each start sample
    ``cfg.oversample_starts`` times."""
    pool = np.arange(len(train_set))
    if cfg.oversample_starts > 1:
        starts = np.flatnonzero(start_samples(train_set.field("ego_status")[:, 0], train_set.field("future_xy"),
                                              train_set.field("future_valid"), cfg.start_below))
        pool = np.concatenate([pool, np.repeat(starts, cfg.oversample_starts - 1)])
    return pool


def to_torch(batch: dict[str, np.ndarray], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """numpy batch from SampleSet.batch -> tensors the model and losses take, on ``device``."""
    out = {k: torch.from_numpy(np.ascontiguousarray(batch[k])).float() for k in TENSOR_FIELDS}
    out["bev"] = torch.from_numpy(batch["bev"]).float()
    out["masks"] = torch.from_numpy(batch["masks"])
    out["command"] = torch.from_numpy(batch["command"]).long()
    out["future_valid"] = torch.from_numpy(batch["future_valid"]).bool()
    out["obstacles_valid"] = torch.from_numpy(batch["obstacles_valid"]).bool()
    return {k: v.to(device) for k, v in out.items()}


def _ratios(inter: np.ndarray, union: np.ndarray) -> np.ndarray:
    """IoU from summed intersections and unions, NaN where the union is empty."""
    return np.where(union > 0, inter / np.maximum(union, 1), np.nan)


def _listed(values: np.ndarray) -> list[float | None]:
    """For JSON: floats, None for NaN."""
    return [None if math.isnan(x) else float(x) for x in values]


@torch.no_grad()
def evaluate(model: MapNet, data: SampleSet, batch_size: int = 64) -> dict:
    """Open-loop validation: L2 (m) per future step and averaged, ADE, map IoU per class, and for
    the collision-aware head the IoU of its future occupancy (``losses.occupied_cells``, valid steps)."""
    model.eval()
    device = next(model.parameters()).device
    sq_err = np.zeros(model.cfg.future_steps)
    counts = np.zeros(model.cfg.future_steps)
    inter = np.zeros(model.cfg.map_classes)
    union = np.zeros(model.cfg.map_classes)
    occ_inter = np.zeros(model.cfg.future_steps)
    occ_union = np.zeros(model.cfg.future_steps)
    for start in range(0, len(data), batch_size):
        b = to_torch(data.batch(np.arange(start, min(start + batch_size, len(data)))), device)
        out = model(b["bev"], b["ego_status"], b["command"])
        err = torch.linalg.norm(out.traj - b["future_xy"], dim=-1)  # (B, T)
        valid = b["future_valid"]
        sq_err += (err * valid).sum(0).cpu().numpy()
        counts += valid.sum(0).cpu().numpy()
        if out.mask_logits:  # the ego-status MLP maps nothing: its IoU stays NaN
            soft, _ = map_targets(b["masks"], out.mask_logits[-1].shape[-1], model.cfg.loss.mask_targets)
            pred, gt = torch.sigmoid(out.mask_logits[-1]) > 0.5, soft > 0.5
            inter += (pred & gt).sum((0, 2, 3)).cpu().numpy()
            union += (pred | gt).sum((0, 2, 3)).cpu().numpy()
        if out.occupancy_logits is not None:
            gt = occupied_cells(b, out.occupancy_logits.shape[-1], float(data.meta["grid"]["resolution"])) > 0.5
            pred = torch.sigmoid(out.occupancy_logits) > 0.5
            steps = b["future_valid"][:, :, None, None]  # past the episode's end nothing is recorded
            occ_inter += (pred & gt & steps).sum((0, 2, 3)).cpu().numpy()
            occ_union += ((pred | gt) & steps).sum((0, 2, 3)).cpu().numpy()
    l2 = sq_err / np.maximum(counts, 1)
    iou = _ratios(inter, union)
    occupancy = {}
    if model.cfg.fusion == "occ":  # pooled over the steps, and per step (it falls with the horizon)
        occupancy = {"occupancy_iou": float(_ratios(occ_inter.sum(), occ_union.sum())),
                     "occupancy_iou_per_step": _listed(_ratios(occ_inter, occ_union))}
    return {
        "samples": len(data),
        "l2_per_step_m": l2.round(4).tolist(),
        "l2_avg_m": float(l2.mean()),
        "l2_at_s": {f"{(k + 1) * 0.5:.1f}": float(l2[k]) for k in (1, 3, 5, 7, 9)},
        "map_iou": _listed(iou),
        "map_miou": float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan"),
        **occupancy,
    }


def train(
    data_dir: Path | list[Path],
    config_name: str,
    out: Path,
    fusion: str = "adaptive",
    cfg: TrainConfig = TrainConfig(),
    resume: bool = False,
    on_step: Callable[[int, int, float], None] | None = None,
    on_epoch: Callable[[int, dict], None] | None = None,
    init_from: Path | None = None,
    overwrite: bool = False,
    allow_test_split: bool = False,
) -> dict:
    """Train from scratch, from the weights of ``init_from`` (fine-tuning: same config, fresh
    optimizer and schedule), or resume from ``out``; return the final validation metrics.

    An existing ``out`` is never silently replaced: it is resumed with ``resume`` or
    overwritten with ``overwrite``, else FileExistsError. Data holding test-split episodes is
    refused (ValueError) unless ``allow_test_split``, which the checkpoint then records."""
    if cfg.collision_loss not in COLLISION_LOSSES:
        raise ValueError(f"--collision-loss: {cfg.collision_loss!r} is not one of {', '.join(COLLISION_LOSSES)}")
    if Path(out).exists() and not (resume or overwrite):
        raise FileExistsError(f"{out} exists: pass --resume to continue its training or --overwrite to replace it")
    roots = list(data_dir) if isinstance(data_dir, (list, tuple)) else [data_dir]
    for root in roots:
        if not (Path(root) / "meta.json").exists():
            raise FileNotFoundError(f"{Path(root) / 'meta.json'}: not a collected dataset (run map-sim collect)")
    test_data = test_split_datasets(roots)
    if test_data and not allow_test_split:
        raise ValueError(f"--data: train refuses test episodes: {'; '.join(test_data)}; pass --allow-test-split to use them")
    torch.set_num_threads(cfg.threads)
    device = torch_device(cfg.device)
    train_set, val_set = SampleSet.open(data_dir, "train"), SampleSet.open(data_dir, "val")
    if len(train_set) == 0 or len(val_set) == 0:
        raise ValueError(f"{_names(data_dir)}: need training and validation episodes (seed % 10 == 9 is validation)")
    model_cfg = get_config(config_name, fusion)
    if cfg.mask_targets not in MASK_TARGETS:
        raise ValueError(f"--mask-targets: {cfg.mask_targets!r} is not one of {', '.join(MASK_TARGETS)}")
    loss = dataclasses.replace(model_cfg.loss, **COLLISION_LOSSES[cfg.collision_loss], gaussian_nll=cfg.gaussian_nll,
                               mask_targets=cfg.mask_targets)
    if cfg.plan_head not in PLAN_HEADS:
        raise ValueError(f"--plan-head: {cfg.plan_head!r} is not one of {', '.join(PLAN_HEADS)}")
    if cfg.plan_head == "mean" and cfg.gaussian_nll:
        raise ValueError("--gaussian-nll: the 'mean' plan head has no σ and ρ to supervise; use --plan-head gaussian")
    model_cfg = dataclasses.replace(model_cfg, loss=loss, plan_head=cfg.plan_head)
    meta_grid, meta_channels = train_set.meta["grid"], train_set.meta["channels"]
    if meta_channels[-1:] == ["signals"]:  # collected with --bev-signals: one input channel more
        model_cfg = dataclasses.replace(model_cfg, bev_channels=model_cfg.bev_channels + 1)
    dropped = [c for c in cfg.drop_channels.split(",") if c]
    unknown = [c for c in dropped if c not in meta_channels]
    if unknown:
        raise ValueError(f"--drop-channels: {unknown[0]!r} is not a channel of {_names(data_dir)} ({', '.join(meta_channels)})")
    model_cfg = dataclasses.replace(model_cfg, dropped_channels=",".join(str(meta_channels.index(c)) for c in dropped),
                                    cooperative=train_set.meta.get("v2x", "none"))
    if meta_grid["size"] != model_cfg.bev_size or len(meta_channels) != model_cfg.bev_channels:
        raise ValueError(
            f"{_names(data_dir)}/meta.json: grid {meta_grid['size']} px with {len(meta_channels)} channels, "
            f"config {config_name!r} expects {model_cfg.bev_size} px with {model_cfg.bev_channels}"
        )
    resolution = float(meta_grid["resolution"])

    torch.manual_seed(cfg.seed)
    model = MapNet(model_cfg)
    if init_from is not None:
        model, _ = load_checkpoint(init_from)
        if model.cfg != model_cfg:
            raise ValueError(f"{init_from}: trained with another config; fine-tune with its --config/--fusion/--collision-loss/--gaussian-nll/--mask-targets/--drop-channels/--plan-head")
    if cfg.oversample_starts < 1:
        raise ValueError(f"--oversample-starts: must be >= 1, got {cfg.oversample_starts}")
    pool = epoch_pool(train_set, cfg)
    steps_per_epoch = math.ceil(len(pool) / cfg.batch_size)
    total_steps = cfg.epochs * steps_per_epoch
    start_epoch, history, elapsed, state = 0, [], 0.0, None
    if resume and Path(out).exists():
        state = load_training_state(out)
        if state is None:
            raise FileNotFoundError(f"{out}.state.pt: no training state to resume from")
        model, _ = load_checkpoint(out)
        if model.cfg != model_cfg:
            raise ValueError(f"{out}: trained with another config; resume with the same --config/--fusion/--collision-loss/--gaussian-nll/--mask-targets/--drop-channels/--plan-head")
        start_epoch, history, elapsed = int(state["epoch"]), list(state["history"]), float(state["elapsed_s"])
    model.to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    if state is not None:
        optimizer.load_state_dict(state["optimizer"])  # its state follows the parameters' device

    for epoch in range(start_epoch, cfg.epochs):
        t0 = time.perf_counter()
        model.train()
        order = np.random.default_rng([cfg.seed, epoch]).permutation(pool)
        shift_rng = np.random.default_rng([cfg.seed, epoch, 1])
        speed_rng = np.random.default_rng([cfg.seed, epoch, 2])
        noise_rng = np.random.default_rng([cfg.seed, epoch, 3])
        running = 0.0
        for step in range(steps_per_epoch):
            batch = train_set.batch(np.sort(order[step * cfg.batch_size : (step + 1) * cfg.batch_size]))
            if cfg.shift_px:
                n = len(batch["command"])
                k = shift_rng.integers(-cfg.shift_px, cfg.shift_px + 1, n) * (shift_rng.random(n) < cfg.shift_probability)
                batch = shift_laterally(batch, k, resolution)
            if cfg.speed_noise:
                batch = noise_speed(batch, noise_rng.normal(0.0, cfg.speed_noise, len(batch["command"])))
            if cfg.speed_dropout:
                batch = drop_speed(batch, speed_dropped(batch["ego_status"][:, 0], speed_rng, cfg.speed_dropout,
                                                        cfg.speed_dropout_below))
            b = to_torch(batch, device)
            out_ = model(b["bev"], b["ego_status"], b["command"])
            terms = total_loss(out_, b, model_cfg.loss, resolution)
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(cfg.lr, epoch * steps_per_epoch + step, total_steps)
            optimizer.zero_grad(set_to_none=True)
            terms["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
            loss = float(terms["loss"].detach())
            running += loss
            if on_step:
                on_step(epoch, step, loss)
        val = evaluate(model, val_set)
        elapsed += time.perf_counter() - t0
        record = {"epoch": epoch + 1, "train_loss": running / steps_per_epoch, "elapsed_s": elapsed, **val}
        history.append(record)
        info = {
            "data": _names(data_dir),
            "init_from": str(init_from) if init_from is not None else None,
            "train_samples": len(train_set),
            "epoch_draws": len(pool),  # train_samples, plus the start samples drawn again
            "val_samples": len(val_set),
            "train_config": dataclasses.asdict(cfg),
            "test_split_data": test_data,  # non-empty only under --allow-test-split
            "history": history,
        }
        save_checkpoint(out, model, info)
        save_training_state(
            out,
            {
                "optimizer": optimizer.state_dict(),
                "epoch": epoch + 1,
                "history": history,
                "elapsed_s": elapsed,
            },
        )
        if on_epoch:
            on_epoch(epoch + 1, record)
    return history[-1] if history else {}


def train_command(
    data_dir: Path, config_name: str, out: Path, *, fusion: str, resume: bool, on_step=None, on_epoch=None, init_from=None,
    overwrite: bool = False, allow_test_split: bool = False, **hyper
) -> dict:
    """The ``map_sim.trainers`` entry point: plain keyword hyper-parameters (TrainConfig fields)."""
    return train(
        data_dir, config_name, out, fusion, TrainConfig(**hyper), resume, on_step, on_epoch, init_from, overwrite,
        allow_test_split,
    )
