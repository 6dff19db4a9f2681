"""MAP checkpoints: weights as safetensors with the config in its metadata.

Loading never executes code from the file: safetensors holds tensors and strings only, and
the optional training state beside it (``CKPT.state.pt``, for resuming) is read with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from map_sim.checkpoint_metadata import checkpoint_metadata, info_record, json_field
from policies.map.config import MapConfig
from policies.map.model import MapNet

FORMAT = "map-sim/map-v1"


def state_path(path: Path) -> Path:
    return Path(str(path) + ".state.pt")


def save_checkpoint(path: Path, model: MapNet, info: dict | None = None) -> None:
    """Write weights and config (atomically: a crash never leaves half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "config": json.dumps(model.cfg.to_dict()), "info": json.dumps(info or {})}
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(tmp), metadata=meta)
    tmp.replace(path)


def read_metadata(path: Path) -> tuple[MapConfig, dict]:
    """Config and info stored in a checkpoint; one-line errors name the file."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint")
    meta = checkpoint_metadata(path)
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if "config" not in meta:
        raise ValueError(f"{path}: metadata field 'config': missing")
    config, info = json_field(path, meta, "config"), info_record(path, meta)
    try:
        cfg = MapConfig.from_dict(config)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: metadata field {exc}" if str(exc).startswith("config") else f"{path}: config: {exc}") from None
    return cfg, info


def load_checkpoint(path: Path) -> tuple[MapNet, dict]:
    """The model (in eval mode) and the info dict stored with it; every tensor must have the
    shape the stored config gives it and be finite (a diverged training's NaN weights would
    otherwise drive, and show up only as rejected plans)."""
    cfg, info = read_metadata(path)
    model = MapNet(cfg)
    weights = load_file(str(path))
    expected = model.state_dict()
    missing = sorted(set(expected) - set(weights))
    unexpected = sorted(set(weights) - set(expected))
    if missing or unexpected:
        raise ValueError(f"{path}: weights do not match the config (missing {missing[:3]}, unexpected {unexpected[:3]})")
    for name, tensor in weights.items():
        if tuple(tensor.shape) != tuple(expected[name].shape):
            raise ValueError(f"{path}: tensor {name!r}: shape {tuple(tensor.shape)}, the config needs {tuple(expected[name].shape)}")
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise ValueError(f"{path}: tensor {name!r}: contains NaN or inf")
    model.load_state_dict(weights)
    return model.eval(), info


def save_training_state(path: Path, state: dict) -> None:
    tmp = state_path(path).with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(state_path(path))


def load_training_state(path: Path) -> dict | None:
    p = state_path(path)
    # on the CPU whatever device wrote it: the optimizer moves its state to its parameters'
    return torch.load(p, weights_only=True, map_location="cpu") if p.exists() else None
