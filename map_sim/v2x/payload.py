"""What a roadside unit sends each frame, serialised to the bytes that would go on air.

A message is a 16-byte header (capture time float64 s, unit index uint16, payload code uint8,
5 bytes of padding) and a body:

- ``bev``: the unit's BEV raster (C, H, W) seen from its pose, bit-packed along W
  (``np.packbits``): C · H · W / 8 bytes (the "BEV fusion" row of the paper's table);
- ``boxes``: its detected agents, one 32-byte record each (id int32; x, y, heading, length,
  width, vx, vy float32, in the unit's frame: m, rad, m/s), after a uint32 count (late fusion);
- ``map``: the map layers (drivable, divider, crosswalk, boundary) within its range, bit-packed
  like ``bev`` (what MAP's POM could use);
- ``none``: nothing is sent.

The size of a message is ``len(encode(...))``, exactly; ``decode`` inverts ``encode``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

PAYLOADS = ("none", "bev", "boxes", "map")
HEADER = struct.Struct("<dHB5x")  # capture time, unit index, payload code
BOX_FIELDS = ("x", "y", "heading", "length", "width", "vx", "vy")
BOX_DTYPE = np.dtype([("id", "<i4"), *((name, "<f4") for name in BOX_FIELDS)])  # 32 bytes


@dataclass(frozen=True)
class UnitMessage:
    """A decoded message, in the sending unit's frame. ``raster`` (C, H, W) uint8 {0, 1} for
    ``bev`` and ``map``; ``boxes`` (N, 7) float32 (BOX_FIELDS) with ``ids`` (N,) int32 for
    ``boxes``; the other left None."""

    payload: str
    unit: int
    capture_s: float
    raster: np.ndarray | None = None
    boxes: np.ndarray | None = None
    ids: np.ndarray | None = None


def encode(message: UnitMessage) -> bytes:
    """The bytes on air for ``message`` (``payload`` not "none")."""
    if message.payload not in PAYLOADS[1:]:
        raise ValueError(f"payload must be one of {', '.join(PAYLOADS[1:])}, got {message.payload!r}")
    head = HEADER.pack(message.capture_s, message.unit, PAYLOADS.index(message.payload))
    if message.payload == "boxes":
        records = np.zeros(len(message.ids), BOX_DTYPE)
        records["id"] = message.ids
        for k, name in enumerate(BOX_FIELDS):
            records[name] = message.boxes[:, k]
        return head + struct.pack("<I", len(records)) + records.tobytes()
    return head + np.packbits(message.raster > 0, axis=-1).tobytes()


def decode(data: bytes, raster_shape: tuple[int, int, int] | None = None) -> UnitMessage:
    """The message ``encode`` wrote; a raster payload needs its (C, H, W) ``raster_shape``
    (fixed by the observation config, so it is not sent)."""
    capture, unit, code = HEADER.unpack_from(data)
    payload = PAYLOADS[code]
    body = data[HEADER.size:]
    if payload == "boxes":
        (n,) = struct.unpack_from("<I", body)
        records = np.frombuffer(body[4:], BOX_DTYPE, count=n)
        boxes = np.stack([records[name] for name in BOX_FIELDS], axis=-1) if n else np.zeros((0, len(BOX_FIELDS)), np.float32)
        return UnitMessage(payload, unit, capture, boxes=boxes.astype(np.float32), ids=records["id"].astype(np.int32))
    if raster_shape is None:
        raise ValueError(f"a {payload} message needs its raster shape to decode")
    c, h, w = raster_shape
    bits = np.frombuffer(body, np.uint8).reshape(c, h, -1)
    return UnitMessage(payload, unit, capture, raster=np.unpackbits(bits, axis=-1, count=w))


def message_size(payload: str, raster_shape: tuple[int, int, int], boxes: int) -> int:
    """``len(encode(m))`` for a message of ``payload`` without building it: rasters
    bit-packed along W, boxes 32 bytes each after their count."""
    if payload == "boxes":
        return HEADER.size + 4 + BOX_DTYPE.itemsize * boxes
    c, h, w = raster_shape
    return HEADER.size + c * h * (-(-w // 8))
