"""V2X payloads: exact serialised sizes and round trips."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from map_sim.v2x.payload import BOX_DTYPE, HEADER, UnitMessage, decode, encode, message_size


def test_sizes_are_the_header_and_the_packed_body():
    assert HEADER.size == 16 and BOX_DTYPE.itemsize == 32
    raster = np.zeros((5, 200, 200), np.uint8)
    bev = encode(UnitMessage("bev", 0, 1.5, raster=raster))
    assert len(bev) == 16 + 5 * 200 * 25 == message_size("bev", (5, 200, 200), 0)  # 25,016 bytes
    boxes = encode(UnitMessage("boxes", 0, 1.5, boxes=np.zeros((3, 7), np.float32), ids=np.arange(3, dtype=np.int32)))
    assert len(boxes) == 16 + 4 + 3 * 32 == message_size("boxes", (5, 200, 200), 3)
    assert len(encode(UnitMessage("map", 0, 0.0, raster=np.zeros((4, 200, 200), np.uint8)))) == 16 + 4 * 200 * 25
    assert message_size("bev", (1, 1, 9), 0) == 16 + 2  # 9 bits take two bytes
    with pytest.raises(ValueError, match="payload must be one of bev, boxes, map"):
        encode(UnitMessage("none", 0, 0.0))


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 6), st.integers(1, 40), st.integers(1, 40), st.integers(0, 2**16 - 1), st.floats(0, 1e4))
def test_a_raster_comes_back_bit_for_bit(c, h, w, unit, capture):
    raster = (np.random.default_rng(h * w).random((c, h, w)) > 0.5).astype(np.uint8)
    back = decode(encode(UnitMessage("bev", unit, capture, raster=raster)), (c, h, w))
    assert (back.payload, back.unit, back.capture_s) == ("bev", unit, capture)
    assert np.array_equal(back.raster, raster)


def test_boxes_come_back_as_float32_with_their_ids():
    boxes = np.random.default_rng(0).normal(size=(4, 7)).astype(np.float32)
    ids = np.array([7, -1, 3, 2**31 - 1], np.int32)
    back = decode(encode(UnitMessage("boxes", 2, 3.25, boxes=boxes, ids=ids)))
    assert np.array_equal(back.boxes, boxes) and np.array_equal(back.ids, ids) and back.unit == 2
    empty = decode(encode(UnitMessage("boxes", 0, 0.0, boxes=np.zeros((0, 7), np.float32), ids=np.zeros(0, np.int32))))
    assert empty.boxes.shape == (0, 7) and len(empty.ids) == 0
    with pytest.raises(ValueError, match="a map message needs its raster shape"):
        decode(encode(UnitMessage("map", 0, 0.0, raster=np.zeros((1, 8, 8), np.uint8))))
