"""A small declarative validator for scene files: every error names the field and value."""

from __future__ import annotations

import dataclasses
import difflib
import math
from typing import Any


class SceneError(ValueError):
    """A scene file or override is invalid. The message names the field and the value."""


REQUIRED = object()


@dataclasses.dataclass(frozen=True)
class Field:
    """One key of a table: kind in {float, int, str, bool, vec3, floats, ints, strs, table, tables,
    number_or_auto}; ``default`` REQUIRED when the key must be given; ``maximum`` inclusive.
    A "table" without ``spec`` has free keys (checked by its user)."""

    kind: str
    default: Any = None
    positive: bool = False
    nonnegative: bool = False
    maximum: float | None = None
    choices: tuple = ()
    spec: dict | None = None
    doc: str = ""


def _fail(path, value, why):
    raise SceneError(f"{path} = {value!r}: {why}")


def _number(path, value, f: Field, integer=False):
    if isinstance(value, bool) or not isinstance(value, int | float):
        _fail(path, value, "expected an integer" if integer else "expected a number")
    if integer and not isinstance(value, int):
        _fail(path, value, "expected an integer")
    if not math.isfinite(value):
        _fail(path, value, "must be finite")
    if f.positive and value <= 0:
        _fail(path, value, "must be > 0")
    if f.nonnegative and value < 0:
        _fail(path, value, "must be >= 0")
    if f.maximum is not None and value > f.maximum:
        _fail(path, value, f"must be <= {f.maximum:g}")
    return int(value) if integer else float(value)


def check_value(path: str, value, f: Field):
    kind = f.kind
    if kind == "float":
        return _number(path, value, f)
    if kind == "int":
        return _number(path, value, f, integer=True)
    if kind == "number_or_auto":
        return value if value == "auto" else _number(path, value, f)
    if kind == "bool":
        if not isinstance(value, bool):
            _fail(path, value, "expected true or false")
        return value
    if kind == "str":
        if not isinstance(value, str):
            _fail(path, value, "expected a string")
        if f.choices and value not in f.choices:
            _fail(path, value, f"must be one of {', '.join(map(repr, f.choices))}")
        return value
    if kind in ("vec3", "floats", "ints", "strs"):
        if not isinstance(value, list):
            _fail(path, value, "expected a list")
        if kind == "vec3" and len(value) != 3:
            _fail(path, value, "expected a list of 3 numbers [x, y, z]")
        item = Field(
            {"vec3": "float", "floats": "float", "ints": "int", "strs": "str"}[kind],
            positive=f.positive,
            nonnegative=f.nonnegative,
            maximum=f.maximum,
            choices=f.choices,
        )
        return [check_value(f"{path}[{i}]", v, item) for i, v in enumerate(value)]
    if kind == "table":
        if not isinstance(value, dict):
            _fail(path, value, "expected a table")
        return dict(value) if f.spec is None else check_table(path, value, f.spec)
    if kind == "tables":
        if isinstance(value, dict):
            value = [value]
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            _fail(path, value, "expected an array of tables ([[...]])")
        return [check_table(f"{path}[{i}]", v, f.spec) for i, v in enumerate(value)]
    raise AssertionError(kind)


def check_table(path: str, table: dict, spec: dict) -> dict:
    """Validate ``table`` against ``spec``: unknown keys, missing keys, types, ranges."""
    prefix = f"{path}." if path else ""
    for key in table:
        if key not in spec:
            close = difflib.get_close_matches(key, list(spec), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SceneError(f"{prefix}{key}: unknown key{hint}; known keys: {', '.join(spec)}")
    out = {}
    for key, f in spec.items():
        if key in table:
            out[key] = check_value(prefix + key, table[key], f)
        elif f.default is REQUIRED:
            raise SceneError(f"{prefix}{key}: required key is missing ({f.doc or f.kind})")
        elif f.kind == "table" and isinstance(f.default, dict):
            out[key] = check_value(prefix + key, f.default, f)
        else:
            out[key] = f.default
    return out
