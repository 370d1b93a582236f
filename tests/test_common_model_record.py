"""common.model_record: a model travels as one flat array and its layout, and comes back exactly."""

from __future__ import annotations

import numpy as np
import pytest

from common.model_record import from_records, pack, to_records, unpack

MODEL = {"actor.0.weight": np.arange(6, dtype=np.float32).reshape(1, 2, 3),
         "actor.0.bias": np.array([[7.5, -1.0]], np.float32), "q1.scale": np.array([[0.25]], np.float32)}


def test_round_trip_is_exact_and_keeps_names_order_and_shapes():
    flat, layout = pack(MODEL)
    assert flat.ndim == 1 and flat.size == 9 and flat.dtype == np.float32
    back = unpack(flat, layout)
    assert list(back) == list(MODEL)
    for name, a in MODEL.items():
        assert back[name].shape == a.shape and np.array_equal(back[name], a)


def test_flower_records_round_trip():
    arrays, config = to_records(MODEL)
    assert list(arrays) == ["flat"]  # one object on the wire
    back = from_records(arrays, config)
    assert all(np.array_equal(back[k], MODEL[k]) for k in MODEL)


def test_mixed_dtypes_and_bad_layouts_are_refused():
    with pytest.raises(ValueError, match="one dtype"):
        pack({"a": np.zeros(2, np.float32), "b": np.zeros(2, np.float64)})
    flat, layout = pack(MODEL)
    with pytest.raises(ValueError, match="needs a 1-D array of 9 values"):
        unpack(flat[:-1], layout)
    with pytest.raises(ValueError, match="malformed"):
        unpack(flat, "{not json")
    with pytest.raises(ValueError, match="needs array 'flat'"):
        arrays, _ = to_records(MODEL)
        from_records(arrays, {})
