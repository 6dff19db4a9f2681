"""Low-level SPD parsing: JSON files, poses, map point strings, with errors naming file and field."""

from __future__ import annotations

import json
import math
import os
import re
from functools import lru_cache
from pathlib import Path

import numpy as np

VAL_SEQUENCES = (
    "0003 0007 0014 0015 0017 0020 0021 0042 0052 0058 0059 0061 0063 0071 0073 0075 0085 0086 0088 0089 0092"
).split()
ROTATION_TOLERANCE = 1e-3  # |R^T R - I| per entry, for rotations stored with a few decimals
_EYE3 = np.eye(3)
_POINT = re.compile(r"^\s*\(?\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*(?:,\s*[-+0-9.eE]+\s*)?\)?\s*$")


class SpdFormatError(ValueError):
    """Malformed SPD input: the message is ``FILE: FIELD: what is wrong``."""

    def __init__(self, path: Path | str, field: str, message: str) -> None:
        super().__init__(f"{path}: {field}: {message}")
        self.path, self.field = str(path), field


def resolve(root: Path, relative: str, path_for_error: Path, field: str) -> Path:
    """``root / relative``, refusing paths that leave ``root`` (absolute, via ``..`` or a link)."""
    if not isinstance(relative, str) or not relative:
        raise SpdFormatError(path_for_error, field, f"expected a relative path, got {relative!r}")
    # os.path on strings: pathlib's resolve and is_relative_to cost ~4x as much per call, and
    # a tree is three files per frame (the root itself is resolved once per root)
    real_root = _real_path(str(root))
    target = os.path.realpath(os.path.join(real_root, relative))
    if target != real_root and not target.startswith(real_root.rstrip(os.sep) + os.sep):
        raise SpdFormatError(path_for_error, field, f"path {relative!r} leaves the dataset root")
    return Path(target)


@lru_cache(maxsize=64)
def _real_path(path: str) -> str:
    return os.path.realpath(path)


def load_json(path: Path) -> object:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise SpdFormatError(path, "(file)", "missing") from None
    except json.JSONDecodeError as exc:
        raise SpdFormatError(path, "(file)", f"bad JSON ({exc.msg} at line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise SpdFormatError(path, "(file)", "not UTF-8 text, so not JSON (a binary file?)") from None
    except OSError as exc:
        raise SpdFormatError(path, "(file)", f"cannot read ({exc.strerror or exc})") from None


def matrix(value: object, shape: tuple[int, ...], path: Path, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SpdFormatError(path, field, f"not numeric: {str(value)[:60]}") from None
    if arr.shape != shape:
        raise SpdFormatError(path, field, f"shape {arr.shape}, expected {shape}")
    if not np.isfinite(arr).all():
        raise SpdFormatError(path, field, "contains NaN or inf")
    return arr


def read_transform(path: Path, nested: bool) -> np.ndarray:
    """A calib file as a 4 × 4 homogeneous transform (p' = R p + t).

    nested: the {"transform": {...}} form of lidar_to_novatel; otherwise top-level keys.
    """
    data = load_json(path)
    block = data.get("transform") if nested and isinstance(data, dict) else data
    if not isinstance(block, dict):
        raise SpdFormatError(path, "transform" if nested else "(root)", "expected an object")
    key = "transform." if nested else ""
    rot = matrix(block.get("rotation"), (3, 3), path, f"{key}rotation")
    # A pose is a rigid motion: a scaled or sheared "rotation" would silently stretch the scene.
    # (np.allclose's test, |x - y| <= atol + rtol |y| with rtol 1e-5, without its overhead)
    if (np.abs(rot.T @ rot - _EYE3) > ROTATION_TOLERANCE + 1e-5 * _EYE3).any() or np.linalg.det(rot) <= 0:
        raise SpdFormatError(path, f"{key}rotation", "not a rotation (expected an orthonormal matrix with determinant 1)")
    trans = matrix(block.get("translation"), (3, 1), path, f"{key}translation")
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, trans[:, 0]
    return t


def parse_point(text: object, path: Path, field: str) -> tuple[float, float]:
    """A map point string ``"(x, y)"`` (an optional z is ignored); never ``eval``."""
    m = _POINT.match(text) if isinstance(text, str) else None
    if m is None:
        raise SpdFormatError(path, field, f"not a point string: {str(text)[:40]!r}")
    return float(m.group(1)), float(m.group(2))


def parse_points(items: object, path: Path, field: str) -> np.ndarray:
    if not isinstance(items, list):
        raise SpdFormatError(path, field, "expected a list of point strings")
    points = np.array([parse_point(p, path, f"{field}[{i}]") for i, p in enumerate(items)]).reshape(-1, 2)
    if not np.isfinite(points).all():
        raise SpdFormatError(path, field, "contains NaN or inf")
    return points


def number(value: object, path: Path, field: str, low: float, high: float) -> float:
    """``value`` as a finite float in [low, high], else SpdFormatError naming the field."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SpdFormatError(path, field, f"not a number: {str(value)[:40]!r}") from None
    if not (math.isfinite(x) and low <= x <= high):
        raise SpdFormatError(path, field, f"{x!r} is outside [{low:g}, {high:g}]")
    return x


def yaw_of(transform: np.ndarray) -> float:
    """Heading (rad) of a transform's x axis in the parent's x-y plane."""
    return float(np.arctan2(transform[1, 0], transform[0, 0]))


def point_text(x: float, y: float) -> str:
    return f"({x:.4f}, {y:.4f})"
