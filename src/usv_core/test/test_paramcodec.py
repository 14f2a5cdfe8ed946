"""Flat ROS 2 parameters <-> parameter dataclasses."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from usv_core.paramcodec import NONE_FLOAT, decode, encode, nest, parameter_types


@dataclass(frozen=True, kw_only=True, slots=True)
class Inner:
    a: float
    b: int


@dataclass(frozen=True, kw_only=True, slots=True)
class Item:
    vessel_id: int
    w: float
    inner: Inner


@dataclass(frozen=True, kw_only=True, slots=True)
class Outer:
    name: str
    flag: bool
    gains: tuple[float, float]
    limit: float | None
    inner: Inner
    items: tuple[Item, ...]


def sample(items: int = 2, limit: float | None = 3.0) -> Outer:
    return Outer(name="x", flag=True, gains=(1.0, 2.0), limit=limit, inner=Inner(a=0.5, b=3),
                 items=tuple(Item(vessel_id=j + 1, w=0.1 * j, inner=Inner(a=j, b=-j)) for j in range(items)))


def test_encode_names_and_values():
    flat = encode(sample())
    assert flat == {
        "name": "x", "flag": True, "gains": [1.0, 2.0], "limit": 3.0, "inner.a": 0.5, "inner.b": 3,
        "items.vessel_id": [1, 2], "items.w": [0.0, 0.1], "items.inner.a": [0.0, 1.0], "items.inner.b": [0, -1],
    }


@pytest.mark.parametrize("items", [0, 1, 3])
@pytest.mark.parametrize("limit", [None, 2.5])
def test_round_trip(items, limit):
    obj = sample(items, limit)
    assert decode(Outer, encode(obj)) == obj


def test_none_and_empty_arrays():
    flat = encode(sample(0, None))
    assert flat["limit"] == NONE_FLOAT
    # a params file cannot carry [], so writers drop empty arrays: they decode as empty
    dropped = {k: v for k, v in flat.items() if v != []}
    assert decode(Outer, dropped).items == ()


def test_missing_scalar_names_it():
    flat = encode(sample())
    del flat["inner.a"]
    with pytest.raises(KeyError, match="inner.a"):
        decode(Outer, flat)


def test_unequal_arrays_rejected():
    flat = encode(sample())
    flat["items.w"] = [0.0]
    with pytest.raises(ValueError, match="items"):
        decode(Outer, flat)


def test_types_and_nesting():
    types = parameter_types(Outer)
    assert types["gains"] == "double_array" and types["items.inner.b"] == "integer_array"
    assert types["flag"] == "bool" and types["limit"] == "double" and types["name"] == "string"
    assert set(types) == set(encode(sample()))
    assert nest({"a.b": 1, "a.c": 2, "d": 3}) == {"a": {"b": 1, "c": 2}, "d": 3}
