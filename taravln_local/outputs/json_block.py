"""Typed JSON objects that write back exactly what they read: the base of the ``results.json`` blocks.

A block is a dataclass whose fields are the keys its readers use. :meth:`JsonBlock.from_json` checks
every known key's value against the field's type hint and raises one :class:`ShapeError` naming the
key's path (``n-samples.effective must be an integer or null; got 'x' (str)``); keys it does not know
are kept in ``unknown``, and the order the keys came in is remembered, so that

    Block.from_json(d).to_json() == d        # same keys, same order, same values

holds for every object ``d`` that passes the check -- a file read and written again is unchanged,
also one written by a newer version. A block made in code (not read) writes every field, in
declaration order. A field's JSON key is its name unless its metadata says ``{"json": "n-samples"}``.

    @dataclass
    class Spread(JsonBlock):
        p50: float | None = None
        p95: float | None = None

    s = Spread.from_json({"p95": 2.0, "p50": 1.0, "total": 3.0})
    s.p50, list(s.to_json())       # (1.0, ['p95', 'p50', 'total'])

The checker knows what these blocks hold: ``str``, ``int``, ``float`` (an int is a number too),
``bool``, ``None``, ``list[X]``, ``dict[str, X]``, unions of those, other blocks, and ``Any``.
"""

from __future__ import annotations

import types
import typing
from dataclasses import MISSING, dataclass, field, fields
from functools import cache
from typing import Any, TypeVar

B = TypeVar("B", bound="JsonBlock")

_WORDS = {str: "a string", int: "an integer", float: "a number", bool: "true or false", type(None): "null"}


class ShapeError(ValueError):
    """A value of the wrong type, or a missing key a block cannot do without; ``path`` names where."""

    def __init__(self, path: str, problem: str):
        super().__init__(f"{path} {problem}")
        self.path = path


def json_key(name: str) -> dict[str, str]:
    """Field metadata for a JSON key that is not a Python name: ``field(metadata=json_key("n-samples"))``."""
    return {"json": name}


@dataclass
class JsonBlock:
    """Base class; subclasses are dataclasses whose fields all have defaults or are required keys."""

    # keys this version does not know, written back as they came
    unknown: dict[str, Any] = field(default_factory=dict, kw_only=True, compare=False, repr=False)
    # the JSON keys in the order they were read; None for a block made in code (every field is written)
    read_keys: tuple[str, ...] | None = field(default=None, kw_only=True, compare=False, repr=False)

    @classmethod
    def from_json(cls: type[B], data: object, where: str = "") -> B:
        """The block of ``data`` (a JSON object); :class:`ShapeError` for the first value of a wrong type."""
        if not isinstance(data, dict):
            raise ShapeError(where or cls.__name__, f"must be an object; got {_show(data)}")
        names, hints = _names_by_key(cls), _hints(cls)
        values = {}
        for key, value in data.items():
            if key in names:
                values[names[key]] = _convert(hints[names[key]], value, f"{where}.{key}" if where else key)
        missing = [k for k, n in names.items() if n not in values and _required(cls, n)]
        if missing:
            raise ShapeError(f"{where}.{missing[0]}" if where else missing[0], "is missing")
        block = cls(**values)
        block.unknown = {k: v for k, v in data.items() if k not in names}
        block.read_keys = tuple(data)
        return block

    def has(self, key: str) -> bool:
        """Whether the object read held ``key`` (always True for a block made in code): tells "absent"
        from "the default" where that matters."""
        return self.read_keys is None or key in self.read_keys

    def to_json(self) -> dict[str, Any]:
        """The JSON object: the keys read, in their order (a field set later is added after them)."""
        names = _names_by_key(type(self))
        order = self.read_keys if self.read_keys is not None else tuple(names)
        out: dict[str, Any] = {}
        for key in order:
            if key in names:
                out[key] = _dump(getattr(self, names[key]))
            elif key in self.unknown:
                out[key] = self.unknown[key]
        for key, name in names.items():  # set in code after reading: written, after what was read
            if key not in out and getattr(self, name) != _default(type(self), name):
                out[key] = _dump(getattr(self, name))
        out.update({k: v for k, v in self.unknown.items() if k not in out})
        return out


# ---------------------------------------------------------------------------------- per-class facts
@cache
def _names_by_key(cls: type) -> dict[str, str]:
    """JSON key -> field name, in declaration order, the base class's bookkeeping fields left out."""
    return {f.metadata.get("json", f.name): f.name for f in fields(cls) if f.name not in ("unknown", "read_keys")}


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _required(cls: type, name: str) -> bool:
    f = next(f for f in fields(cls) if f.name == name)
    return f.default is MISSING and f.default_factory is MISSING


def _default(cls: type, name: str) -> object:
    f = next(f for f in fields(cls) if f.name == name)
    if f.default is not MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not MISSING else MISSING


# ------------------------------------------------------------------------------- checks, conversion
def _show(value: object) -> str:
    if value is None:
        return "null"
    text = repr(value)
    return f"{text[:60]}... ({type(value).__name__})" if len(text) > 60 else f"{text} ({type(value).__name__})"


def _arms(tp: Any) -> tuple[Any, ...]:
    """The members of a union (``X | None`` -> ``(X, NoneType)``), or ``(tp,)``."""
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        return typing.get_args(tp)
    return (tp,)


def _describe(tp: Any) -> str:
    words = []
    for arm in _arms(tp):
        origin = typing.get_origin(arm)
        words.append(_WORDS.get(arm) or ("a list" if origin is list else "an object"))
    return " or ".join(dict.fromkeys(words))


def _fits(arm: Any, value: object) -> bool:
    """Whether ``value`` has the outer kind of ``arm`` (what a union picks its member by)."""
    if arm is Any:
        return True
    origin = typing.get_origin(arm) or arm
    if origin in (int, float):
        return isinstance(value, (int, float) if origin is float else int) and not isinstance(value, bool)
    if isinstance(origin, type) and issubclass(origin, JsonBlock):
        return isinstance(value, dict)
    return isinstance(value, origin)


def _convert(tp: Any, value: object, path: str) -> Any:
    """``value`` checked against ``tp``; objects of block type become blocks, all else is kept as is."""
    arm = next((a for a in _arms(tp) if _fits(a, value)), None)
    if arm is None:
        raise ShapeError(path, f"must be {_describe(tp)}; got {_show(value)}")
    origin, args = typing.get_origin(arm), typing.get_args(arm)
    if isinstance(arm, type) and issubclass(arm, JsonBlock):
        return arm.from_json(value, path)
    if origin is list and args:
        return [_convert(args[0], v, f"{path}[{i}]") for i, v in enumerate(value)]  # type: ignore[arg-type]
    if origin is dict and args:
        return {k: _convert(args[1], v, f"{path}.{k}") for k, v in value.items()}  # type: ignore[union-attr]
    return value


def _dump(value: object) -> object:
    if isinstance(value, JsonBlock):
        return value.to_json()
    if isinstance(value, list):
        return [_dump(v) for v in value]
    if isinstance(value, dict):
        return {k: _dump(v) for k, v in value.items()}
    return value
