"""Typed checks of TOML tables: each field described once, one message per mistake.

A table's :class:`Schema` lists its :class:`Field` s: the name, the kind of value,
whether it is required (or its default), and for numbers the bounds, each
inclusive or exclusive.  Numbers must be finite: NaN and inf never pass.
A :class:`Checker`, bound to a source (a file name) and an exception class,
applies them; every message reads ``SOURCE: KEY: what is wrong``:

* :meth:`Checker.keys`: unknown keys (with a did-you-mean) and missing required keys;
* :meth:`Checker.check`: one value against its field (kind, finiteness, then bounds,
  choices and non-empty strings; ``bounds=False`` stops after the kind, for a file
  whose values a record validates again);
* :func:`read_toml`: reading a file (regular, at most :data:`MAX_FILE_BYTES`, UTF-8, TOML,
  nesting and integers within what the parser handles).

Records built in code (a robot config) run the same field checks on their
attributes, so a file and code meet the same rules and the same messages.
"""

from __future__ import annotations

import difflib
import math
import stat
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from types import MappingProxyType
from typing import Any

__all__ = ["MAX_FILE_BYTES", "POSITIVE", "Checker", "Field", "Kind", "Schema", "read_toml"]

#: the largest file :func:`read_toml` reads
MAX_FILE_BYTES = 1 << 20
#: the bounds of a value that must be > 0: ``Field(name, Kind.NUMBER, **POSITIVE)``
POSITIVE: Mapping[str, Any] = MappingProxyType({"minimum": 0, "min_exclusive": True})


class Kind(Enum):
    """The kind of value a field holds (what the checker returns for it)."""

    INT = "int"  # an integer (not a boolean), returned as is
    NUMBER = "number"  # a finite int or float, returned as is
    FLOAT = "float"  # a finite int or float, returned as a float
    STR = "str"
    BOOL = "bool"
    POINT = "point"  # [x, y] of finite numbers, returned as a tuple of two floats
    TABLE = "table"  # a sub-table ([name]), its keys checked with its own schema
    TABLES = "tables"  # an array of tables ([[name]])
    ANY = "any"  # not checked


@dataclass(frozen=True)
class Field:
    """One key of a table and what its value must be.

    ``minimum`` / ``maximum`` bound INT, NUMBER and FLOAT values (inclusive unless
    ``min_exclusive`` / ``max_exclusive``); ``choices`` lists the allowed strings;
    ``nonempty`` refuses ""; ``expect`` names what a string stands for in
    messages ("a path"); ``nullable`` lets None pass (a record's absent value);
    ``default`` is what :meth:`Checker.get` checks and returns for a missing key.
    """

    name: str
    kind: Kind
    required: bool = False
    default: Any = None
    minimum: float | None = None
    maximum: float | None = None
    min_exclusive: bool = False
    max_exclusive: bool = False
    choices: tuple[str, ...] = ()
    nonempty: bool = False
    expect: str = ""
    nullable: bool = False

    def __post_init__(self) -> None:
        for bound in (self.minimum, self.maximum):
            if bound is not None and not math.isfinite(bound):
                raise ValueError(f"field {self.name}: bounds must be finite, got {bound!r}")
        if self.minimum is not None and self.maximum is not None and self.minimum > self.maximum:
            raise ValueError(f"field {self.name}: minimum {self.minimum} > maximum {self.maximum}")

    def bounds_text(self) -> str:
        """The bounds as messages state them: ``in 1..63``, ``> 0``, ``>= 0.0 and < 1``."""
        lo, hi = self.minimum, self.maximum
        if lo is not None and hi is not None and not (self.min_exclusive or self.max_exclusive):
            return f"in {lo}..{hi}"
        parts = []
        if lo is not None:
            parts.append(f"{'>' if self.min_exclusive else '>='} {lo}")
        if hi is not None:
            parts.append(f"{'<' if self.max_exclusive else '<='} {hi}")
        return " and ".join(parts)

    def violated_bound(self, value: float) -> str | None:
        """The bound ``value`` breaks (``> 0``, ``<= 5``), or None if it is within them."""
        lo, hi = self.minimum, self.maximum
        if lo is not None and (value <= lo if self.min_exclusive else value < lo):
            return f"{'>' if self.min_exclusive else '>='} {lo}"
        if hi is not None and (value >= hi if self.max_exclusive else value > hi):
            return f"{'<' if self.max_exclusive else '<='} {hi}"
        return None


class Schema:
    """The fields of one table, in the order they are checked."""

    def __init__(self, fields: Iterable[Field]) -> None:
        self.fields = tuple(fields)
        self._by_name = {f.name: f for f in self.fields}
        if len(self._by_name) != len(self.fields):
            raise ValueError("a schema names each field once")

    def __getitem__(self, name: str) -> Field:
        return self._by_name[name]

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __iter__(self) -> Iterator[Field]:
        return iter(self.fields)

    @property
    def names(self) -> frozenset[str]:
        return frozenset(self._by_name)

    @property
    def required(self) -> tuple[str, ...]:
        """Required keys, sorted (the order they are reported missing in)."""
        return tuple(sorted(f.name for f in self.fields if f.required))


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_finite(value: int | float) -> bool:
    """Finite as a float: an integer no float holds (1e400 written out) is not."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _short(value: Any) -> str:
    """``repr(value)``, a long one cut short (an integer of hundreds of digits)."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}...{text[-10:]} ({len(text)} characters)"


_POINT_ELEMENT = Field("", Kind.FLOAT)


class Checker:
    """Applies schemas to the tables of one source; ``error`` is the exception raised."""

    def __init__(self, source: str, error: Callable[[str], Exception]) -> None:
        self.source = source
        self.error = error

    def fail(self, key: str, msg: str) -> Exception:
        """The exception for ``msg`` about ``key`` (to raise)."""
        return self.error(f"{self.source}: {key}: {msg}")

    def keys(self, table: Any, schema: Schema, where: str = "") -> dict[str, Any]:
        """``table`` itself once it is a table with only known keys and every required one."""
        if not isinstance(table, dict):
            raise self.fail(where, f"expected a table, got {type(table).__name__}")
        allowed = sorted(schema.names)
        for k in table:
            if k not in schema:
                hint = difflib.get_close_matches(k, allowed, n=1)
                extra = f" (did you mean '{hint[0]}'?)" if hint else ""
                raise self.fail(_join(where, k), f"unknown key{extra}; allowed: {', '.join(allowed)}")
        for k in schema.required:
            if k not in table:
                raise self.fail(_join(where, k), "missing required key")
        return table

    def get(self, table: Mapping[str, Any], field: Field, where: str = "") -> Any:
        """The checked value of ``field`` in ``table``, or its checked default if absent."""
        return self.check(field, table.get(field.name, field.default), _join(where, field.name))

    def check(self, field: Field, value: Any, key: str | None = None, *, bounds: bool = True) -> Any:
        """``value`` as ``field`` holds it (see :class:`Kind`); raises naming ``key``.

        With ``bounds=False`` only the kind (and finiteness) is checked.
        """
        key = field.name if key is None else key
        if value is None and field.nullable:
            return None
        kind = field.kind
        if kind is Kind.INT:
            if not _is_int(value):
                raise self.fail(key, f"expected an integer, got {type(value).__name__} {_short(value)}")
            if bounds and field.violated_bound(value) is not None:
                raise self.fail(key, f"expected an integer {field.bounds_text()}, got {_short(value)}")
            return value
        if kind is Kind.NUMBER or kind is Kind.FLOAT:
            if not _is_number(value):
                raise self.fail(key, f"expected a number, got {type(value).__name__} {_short(value)}")
            if not _is_finite(value):
                raise self.fail(key, f"must be finite, got {_short(value)}")
            broken = field.violated_bound(value) if bounds else None
            if broken is not None:
                raise self.fail(key, f"must be {broken}, got {_short(value)}")
            return float(value) if kind is Kind.FLOAT else value
        if kind is Kind.STR:
            if not isinstance(value, str):
                raise self.fail(key, f"expected a string, got {type(value).__name__} {_short(value)}")
            if bounds:
                self._string(field, value, key)
            return value
        if kind is Kind.BOOL:
            if not isinstance(value, bool):
                raise self.fail(key, f"expected true or false, got {type(value).__name__} {_short(value)}")
            return value
        if kind is Kind.POINT:
            if not isinstance(value, (list, tuple)) or len(value) != 2:
                raise self.fail(key, f"expected a point [x, y], got {_short(value)}")
            return (
                self.check(_POINT_ELEMENT, value[0], f"{key}[0]"),
                self.check(_POINT_ELEMENT, value[1], f"{key}[1]"),
            )
        if kind is Kind.TABLE:
            if not isinstance(value, dict):
                raise self.fail(key, f"expected a table ([{key}]), got {type(value).__name__}")
            return value
        if kind is Kind.TABLES:
            if not isinstance(value, list):
                raise self.fail(key, f"expected an array of tables ([[{key}]]), got {type(value).__name__}")
            return value
        return value

    def _string(self, field: Field, value: str, key: str) -> None:
        if field.choices and value not in field.choices:
            hint = difflib.get_close_matches(value, field.choices, n=1)
            extra = f" (did you mean '{hint[0]}'?)" if hint else ""
            raise self.fail(key, f"expected one of {', '.join(field.choices)}, got {_short(value)}{extra}")
        if field.nonempty and not value:
            raise self.fail(key, f"expected {field.expect or 'a non-empty string'}, got {_short(value)}")


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def read_toml(
    path: str | Path, error: Callable[[str], Exception], *, max_bytes: int = MAX_FILE_BYTES
) -> dict[str, Any]:
    """The parsed TOML of the file ``path``; any failure raises ``error`` with one line
    naming the file: unreadable, not a regular file, larger than ``max_bytes``, not
    UTF-8, not valid TOML (nesting deeper than the parser's recursion and integers longer
    than Python converts included)."""
    p = Path(path)
    too_large = f"{p}: cannot read: larger than {max_bytes} bytes"
    try:
        info = p.stat()
    except OSError as exc:
        raise error(f"{p}: cannot read: {exc.strerror or exc}") from None
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{p}: cannot read: not a regular file")
    if info.st_size > max_bytes:
        raise error(too_large)
    try:
        with p.open("rb") as f:
            raw = f.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{p}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > max_bytes:  # it grew since stat()
        raise error(too_large)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{p}: cannot read: not UTF-8 text (byte {exc.start})") from None
    # universal newlines, as text-mode reading gives them
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{p}: not valid TOML: {exc}") from None
    except RecursionError:  # the parser recurses once per level of arrays or inline tables
        raise error(f"{p}: not valid TOML: arrays or inline tables nested too deeply") from None
    except ValueError as exc:  # an integer beyond Python's int-string conversion limit
        raise error(f"{p}: not valid TOML: {str(exc).split(';')[0]}") from None
