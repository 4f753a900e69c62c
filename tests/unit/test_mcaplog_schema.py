"""Typed records: schemas generated from the types, JSON both ways, jsonschema validation.

The generator's rules are checked on a small record of every supported field type.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, Literal

import jsonschema
import pytest

from gcs_alloc.alloc import Vehicle
from gcs_alloc.mcaplog.errors import RecordError
from gcs_alloc.mcaplog.schema import JsonRecord, Meta, json_schema, schema_errors
from gcs_alloc.mcaplog.writer import encode_json

# --- the generator on one record of every supported field type -------------------------------


@dataclass(frozen=True, slots=True, kw_only=True)
class Leaf(JsonRecord):
    """A leaf.

    Only the first paragraph goes into the schema."""

    n: int


@dataclass(frozen=True, slots=True, kw_only=True)
class Toy(JsonRecord):
    """A toy record."""

    SCHEMA_NAME: ClassVar[str] = "test.Toy"

    i: int
    x: float
    s: Annotated[str, Meta("a string")]
    b: bool
    opt: float | None = None
    nullable: str | None
    kind: Literal["a", "b"]
    vec: Annotated[tuple[float, ...], Meta(min_items=2, max_items=3)]
    pair: tuple[str, str]
    names: Mapping[str, str | None]
    anything: Mapping[str, Any] = field(default_factory=dict)
    leaf: Leaf | None
    leaves: tuple[Leaf, ...] = ()
    matrix: Sequence[Sequence[float | None]] = ()
    raw: Any = None
    either: str | int = 0


def toy(**changes: Any) -> Toy:
    args: dict[str, Any] = {
        "i": 1, "x": 2.5, "s": "s", "b": True, "nullable": None, "kind": "a", "vec": (1.0, 2.0),
        "pair": ("p", "q"), "names": {"1": None}, "leaf": Leaf(n=3),
        "leaves": (Leaf(n=4), Leaf(n=5)), "matrix": [[1.0, None]],
    }
    args.update(changes)
    return Toy(**args)


def test_the_schema_follows_the_annotations() -> None:
    leaf = {"type": "object", "description": "A leaf.", "properties": {"n": {"type": "integer"}},
            "required": ["n"]}
    assert json_schema(Toy) == {
        "title": "test.Toy",
        "type": "object",
        "description": "A toy record.",
        "properties": {
            "i": {"type": "integer"},
            "x": {"type": "number"},
            "s": {"type": "string", "description": "a string"},
            "b": {"type": "boolean"},
            "opt": {"type": ["number", "null"]},
            "nullable": {"type": ["string", "null"]},
            "kind": {"type": "string", "enum": ["a", "b"]},
            "vec": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 3},
            "pair": {"type": "array", "items": {"type": "string"}, "minItems": 2, "maxItems": 2},
            "names": {"type": "object", "additionalProperties": {"type": ["string", "null"]}},
            "anything": {"type": "object"},
            "leaf": {**leaf, "type": ["object", "null"]},
            "leaves": {"type": "array", "items": leaf},
            "matrix": {"type": "array",
                       "items": {"type": "array", "items": {"type": ["number", "null"]}}},
            "raw": {},
            "either": {"type": ["string", "integer"]},
        },
        "required": ["i", "x", "s", "b", "nullable", "kind", "vec", "pair", "names", "leaf"],
    }
    jsonschema.Draft202012Validator.check_schema(json_schema(Toy))
    assert json_schema(Toy) is not json_schema(Toy)  # a copy: the caller may change it


def test_types_with_no_json_form_are_refused() -> None:
    @dataclass(frozen=True, slots=True, kw_only=True)
    class BadSet(JsonRecord):
        x: set[int]

    @dataclass(frozen=True, slots=True, kw_only=True)
    class BadTuple(JsonRecord):
        x: tuple[int, str]

    @dataclass(frozen=True, slots=True, kw_only=True)
    class BadKeys(JsonRecord):
        x: Mapping[int, str]

    @dataclass(frozen=True, slots=True, kw_only=True)
    class BadUnion(JsonRecord):
        x: Leaf | str

    for bad in (BadSet, BadTuple, BadKeys):
        with pytest.raises(TypeError):
            json_schema(bad)
    with pytest.raises(TypeError, match="not all scalars"):
        BadUnion(x="s").to_json()
    with pytest.raises(TypeError, match="not a JsonRecord"):
        json_schema(Vehicle)


def test_to_json_writes_lists_and_leaves_out_unset_optional_fields() -> None:
    out = toy().to_json()
    assert out == {"i": 1, "x": 2.5, "s": "s", "b": True, "nullable": None, "kind": "a",
                   "vec": [1.0, 2.0], "pair": ["p", "q"], "names": {"1": None}, "anything": {},
                   "leaf": {"n": 3}, "leaves": [{"n": 4}, {"n": 5}], "matrix": [[1.0, None]],
                   "either": 0}
    assert list(out) == [f for f in Toy.__dataclass_fields__ if f in out]  # declaration order
    assert "opt" not in out and "raw" not in out  # defaulted and None: not written
    assert out["nullable"] is None  # required: written as null
    assert schema_errors(out, json_schema(Toy)) == []
    assert json.loads(encode_json(out)) == out


def test_from_json_builds_the_type_back() -> None:
    record = toy(opt=0.5, raw={"k": [1]}, either="e")
    assert Toy.from_json(json.loads(json.dumps(record.to_json()))) == record
    data = record.to_json()
    data["x"] = 2  # a JSON number without a fraction: still a float field
    data["i"] = 1.0  # and this is a JSON Schema integer: still an int field
    data["future_field"] = "ignored"  # written by a newer version
    back = Toy.from_json(data)
    assert back.x == 2.0 and type(back.x) is float
    assert back.i == 1 and type(back.i) is int
    assert back.vec == (1.0, 2.0) and isinstance(back.leaves[0], Leaf)
    assert back.matrix == [[1.0, None]]  # Sequence fields stay the lists they are


def test_a_broken_record_is_refused_naming_the_field() -> None:
    data = toy().to_json()
    data["leaves"][1]["n"] = "five"
    with pytest.raises(RecordError, match=r"^test\.Toy: \$\.leaves\[1\]\.n: expected integer, "
                                          r"got str 'five'$"):
        Toy.from_json(data)
    data = toy().to_json()
    del data["kind"]
    data["vec"] = [1.0]
    with pytest.raises(RecordError, match=r"\$\.vec: \[1\.0\] is too short \(and 1 more\)"):
        Toy.from_json(data, topic="/toy")
    with pytest.raises(RecordError, match="^/toy: expected a JSON object, got list$"):
        Toy.from_json([1], topic="/toy")
    data = toy().to_json()
    del data["i"]
    with pytest.raises(RecordError, match="missing field 'i'"):
        Toy.from_json(data, validate=False)
