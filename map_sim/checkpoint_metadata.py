"""A safetensors checkpoint's metadata read without torch: the JSON fields the trainer writes
beside the weights (``policies/map/checkpoint.py`` parses the model config on top), so that
``map_sim`` (``map-sim chain-status``) reads a round's training record without a planner."""

from __future__ import annotations

import json
from pathlib import Path


def checkpoint_metadata(path: Path) -> dict[str, str]:
    """The file's metadata strings; ValueError naming the file where it is not safetensors."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), framework="numpy") as f:
            return f.metadata() or {}
    except (SafetensorError, OSError) as exc:
        raise ValueError(f"{path}: not a safetensors checkpoint ({exc})") from None


def json_field(path: Path, meta: dict[str, str], key: str) -> object:
    """Metadata field ``key`` parsed as JSON (``{}`` where absent); one-line errors name the
    file and the field."""
    try:
        return json.loads(meta.get(key, "{}"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: metadata field {key!r}: not JSON ({exc.msg})") from None


def info_record(path: Path, meta: dict[str, str] | None = None) -> dict:
    """The ``info`` record (data, samples, training history) of the checkpoint at ``path``,
    from its ``meta`` where already read."""
    info = json_field(path, checkpoint_metadata(path) if meta is None else meta, "info")
    if not isinstance(info, dict):
        raise ValueError(f"{path}: metadata field 'info': expected an object")
    return info
