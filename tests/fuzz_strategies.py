"""Hypothesis strategies for the input files a user gives the stack: scenario and robot config
TOML files, score-table files (tests/test_fuzz_inputs.py).

Most inputs are valid files mutated field by field, with values drawn around the bounds the
validators enforce (so that a good share of them is accepted and the deep checks run), then
rendered to TOML text or table bytes; some are mutated again as raw bytes (bit flips,
truncation, insertions, invalid UTF-8), some are raw garbage or deep nesting.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
import sys
from dataclasses import dataclass
from typing import Any

from hypothesis import strategies as st

#: the largest integer the file readers turn into a number, beyond it TOML and JSON refuse it
#: (Python's int-string conversion limit)
INT_DIGITS = sys.get_int_max_str_digits() or 4300


class Raw(str):
    """Text put into a rendered file as it is: what no Python value spells (a 5000-digit
    integer, a date, nesting too deep to build)."""


# --- numbers ------------------------------------------------------------------------------------

#: numbers that break naive checks: signed zeros, the smallest and largest floats, non-finite ones
EDGE_FLOATS = (
    0.0,
    -0.0,
    5e-324,
    -5e-324,
    2.2250738585072014e-308,
    1e-300,
    1e-12,
    1e300,
    -1e300,
    1.7976931348623157e308,
    -1.7976931348623157e308,
    math.inf,
    -math.inf,
    math.nan,
)
#: integers beyond what a float holds (1e400) or a 64-bit integer (2**63)
HUGE_INTS = (2**63, -(2**63) - 1, 2**64, 10**400, -(10**400))


def huge_int_text() -> st.SearchStrategy[Raw]:
    """An integer literal with about as many digits as the readers allow, or more."""
    return st.sampled_from((INT_DIGITS - 1, INT_DIGITS, INT_DIGITS + 1, 2 * INT_DIGITS)).map(lambda n: Raw("9" * n))


def near(bound: float) -> st.SearchStrategy[float]:
    """``bound`` itself and the floats right beside it (a step, a relative 1e-9, a little)."""
    return st.sampled_from(
        (
            bound,
            math.nextafter(bound, -math.inf),
            math.nextafter(bound, math.inf),
            bound * (1 - 1e-9) if bound else -1e-9,
            bound * (1 + 1e-9) if bound else 1e-9,
            bound - 0.01,
            bound + 0.01,
        )
    )


def numbers(
    lo: float | None,
    hi: float | None,
    *,
    integer: bool = False,
    lo_open: bool = False,
    hi_open: bool = False,
    valid: bool = False,
) -> st.SearchStrategy[Any]:
    """A value for a number field bounded by ``lo`` .. ``hi`` (None: unbounded; ``lo_open``,
    ``hi_open``: the bound itself is out). With ``valid`` only values within the bounds, often
    the extreme ones (the bound, the float right inside it); without, often values at or just
    beside the bounds and sometimes any number (NaN, inf, a huge integer, a float for an integer)."""
    if integer:
        a = int(lo) + lo_open if lo is not None else -(2**31)
        b = int(hi) - hi_open if hi is not None else 2**31
        inside_i = st.integers(a, b)
        if valid:
            return st.one_of(inside_i, st.sampled_from(sorted({a, b})))
        edges_i = st.sampled_from(sorted({a - 1, a, a + 1, b - 1, b, b + 1, 0, -1}))
        wild_i = st.one_of(st.integers(), st.sampled_from(HUGE_INTS), st.sampled_from(EDGE_FLOATS))
        return st.one_of(inside_i, inside_i, edges_i, wild_i)
    a_f = lo if lo is not None else -1e6
    b_f = hi if hi is not None else 1e6
    inside = st.floats(a_f, b_f, exclude_min=lo_open and lo is not None, exclude_max=hi_open and hi is not None)
    first = math.nextafter(a_f, math.inf) if lo_open else a_f
    last = math.nextafter(b_f, -math.inf) if hi_open else b_f
    extremes = st.sampled_from((first, last, first + (last - first) * 1e-9, last - (last - first) * 1e-9))
    if valid:
        return st.one_of(inside, inside, inside, extremes)
    edges = st.one_of(*(near(x) for x in (lo, hi) if x is not None)) if (lo, hi) != (None, None) else near(0.0)
    whole = st.integers(math.floor(a_f), math.ceil(b_f))  # an integer where a float is expected
    wild = st.one_of(st.sampled_from(EDGE_FLOATS), st.sampled_from(HUGE_INTS), st.floats())
    return st.one_of(inside, inside, extremes, edges, whole, wild)


# --- wrong values and keys ----------------------------------------------------------------------


def deep(depth: int, open_: str = "[", close: str = "]", leaf: str = "1") -> Raw:
    """A value nested ``depth`` deep: arrays by default, inline tables with ``{a = ``."""
    return Raw(open_ * depth + leaf + close * depth)


def deep_values() -> st.SearchStrategy[Raw]:
    depth = st.sampled_from((2, 10, 100, 500, 1000, 3000, 20_000))
    return st.one_of(depth.map(deep), depth.map(lambda d: deep(d, "{a = ", "}")))


#: TOML values of types no field takes
OTHER_TOML = (
    Raw("1979-05-27T07:32:00Z"),
    Raw("1979-05-27"),
    Raw("07:32:00"),
    Raw("0x7f"),
    Raw("0o17"),
    Raw("0b101"),
    Raw("1_000.5"),
    Raw("+inf"),
    Raw("-nan"),
    Raw("'literal'"),
    Raw('"""multi\nline"""'),
)


def wrong_values() -> st.SearchStrategy[Any]:
    """Any value at all, mostly of a kind the field does not take."""
    leaf = st.one_of(
        st.sampled_from(EDGE_FLOATS),
        st.sampled_from(HUGE_INTS),
        st.integers(),
        st.floats(),
        st.booleans(),
        st.text(max_size=12),
        st.sampled_from(OTHER_TOML),
    )
    return st.one_of(
        leaf,
        huge_int_text(),
        deep_values(),
        st.lists(leaf, max_size=4),
        st.dictionaries(st.text(min_size=1, max_size=6), leaf, max_size=3),
        st.just([]),
        st.just({}),
    )


def typo(word: str) -> st.SearchStrategy[str]:
    """``word`` misspelt once: a letter dropped, doubled, swapped or changed, or the case changed."""

    def spoil(args: tuple[int, int, str]) -> str:
        how, i, c = args
        if not word:  # an empty key (an earlier mutation's): a letter is all there is to add
            return c
        i %= len(word)
        if how == 0:
            return word[:i] + word[i + 1 :]
        if how == 1:
            return word[:i] + word[i] + word[i:]
        if how == 2 and len(word) > 1:
            j = min(i + 1, len(word) - 1)
            return word[:i] + word[j] + word[i] + word[j + 1 :] if j != i else word + c
        if how == 3:
            return word[:i] + c + word[i + 1 :]
        return word.upper() if how == 4 else word + c

    return st.tuples(st.integers(0, 5), st.integers(0, 64), st.sampled_from("aeixz_-1 .")).map(spoil)


# --- TOML text ----------------------------------------------------------------------------------


def toml_key(k: str) -> str:
    if k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k):
        return k
    return toml_string(k)


def toml_string(s: str) -> str:
    # JSON's escapes are TOML's (ensure_ascii off: no surrogate pairs); DEL must be escaped too
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def toml_value(v: Any) -> str:
    """``v`` as a TOML value (inline tables for dicts)."""
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # 'inf', '-inf', 'nan', '1e-300': TOML spells them alike
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(str(k))} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_document(doc: dict[str, Any], sections: bool) -> str:
    """``doc`` as a TOML file; with ``sections`` its tables are ``[name]`` sections and its
    arrays of tables ``[[name]]`` blocks (as people write them), else all inline."""
    head, tail = [], []
    for k, v in doc.items():
        key = toml_key(str(k))
        if sections and isinstance(v, dict) and not isinstance(v, Raw):
            tail.append(f"[{key}]")
            tail.extend(f"{toml_key(str(a))} = {toml_value(b)}" for a, b in v.items())
        elif sections and isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for x in v:
                tail.append(f"[[{key}]]")
                tail.extend(f"{toml_key(str(a))} = {toml_value(b)}" for a, b in x.items())
        else:
            head.append(f"{key} = {toml_value(v)}")
    return "\n".join(head + tail) + "\n"


# --- mutating a document field by field -----------------------------------------------------------


def _slots(doc: Any, path: tuple = ()) -> list[tuple]:
    """Every (path to a container, key in it) of a document's tree."""
    out: list[tuple] = []
    if isinstance(doc, dict) and not isinstance(doc, Raw):
        for k, v in doc.items():
            out.append((path, k))
            out.extend(_slots(v, (*path, k)))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out.append((path, i))
            out.extend(_slots(v, (*path, i)))
    return out


def _at(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def _copy(doc: Any) -> Any:
    if isinstance(doc, dict) and not isinstance(doc, Raw):
        return {k: _copy(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_copy(v) for v in doc]
    return doc


@st.composite
def mutated(draw: st.DrawFn, doc: dict[str, Any], values: dict[str, st.SearchStrategy[Any]]) -> dict[str, Any]:
    """``doc`` with up to three fields changed: a value replaced (drawn from ``values`` by key
    name when it has one: a value near its bounds; otherwise a wrong value), a key dropped,
    misspelt or added, an element of an array removed or doubled."""
    doc = _copy(doc)
    for _ in range(draw(st.integers(0, 3))):
        slots = _slots(doc)
        if not slots:
            break
        path, key = draw(st.sampled_from(slots))
        parent = _at(doc, path)
        how = draw(st.sampled_from(("value", "value", "value", "wrong", "drop", "typo", "add", "double")))
        if how == "value" and isinstance(key, str) and key in values:
            parent[key] = draw(values[key])
        elif how in ("value", "wrong"):
            parent[key] = draw(wrong_values())
        elif how == "drop":
            del parent[key]
        elif how == "typo" and isinstance(key, str):
            new = draw(typo(key))
            parent[new] = parent.pop(key)
        elif how == "add" and isinstance(parent, dict):
            parent[draw(st.one_of(st.sampled_from(sorted(values)).flatmap(typo), st.text(max_size=8)))] = draw(
                wrong_values()
            )
        elif how == "double" and isinstance(parent, list):
            parent.insert(int(key), _copy(parent[key]))
    return doc


#: one byte-level change: (what, where, how far into the data or its head, bit, bytes)
Edit = tuple[str, bool, int, int, bytes]


def byte_edits() -> st.SearchStrategy[list[Edit]]:
    """One to four byte-level changes, applied with :func:`apply_edits`: bit flips, a byte set,
    bytes inserted or removed, truncation, invalid UTF-8.  (The data is neither drawn nor an
    argument: Hypothesis keeps what each case draws, which would be 4 MB for a table file.)"""
    edit = st.tuples(
        st.sampled_from(("flip", "set", "insert", "delete", "truncate", "bad_utf8")),
        st.booleans(),  # in the data's head (a header), or anywhere
        st.integers(0, 2**32),
        st.integers(0, 255),
        st.one_of(
            st.binary(min_size=1, max_size=8),
            st.sampled_from((b"\xff", b"\xc3", b"\xed\xa0\x80", b"\xe2\x82", b"\x00", b"\r")),
        ),
    )
    return st.lists(edit, min_size=1, max_size=4)


def apply_edits(data: bytes, edits: list[Edit], hot: int | None = None) -> bytes:
    """``data`` with ``edits`` made; an edit marked for the head falls below ``hot``."""
    buf = bytearray(data)
    for how, in_head, at, value, extra in edits:
        n = len(buf)
        span = min(hot, n) if hot and in_head else n
        pos = at % span if span else 0
        if how == "flip" and n:
            buf[pos] ^= 1 << (value % 8)
        elif how == "set" and n:
            buf[pos] = value
        elif how == "insert" or how == "bad_utf8":
            buf[pos:pos] = extra
        elif how == "delete" and n:
            del buf[pos : pos + 1 + value % 8]
        elif how == "truncate":
            del buf[pos:]
    return bytes(buf)


def raw_mutated(data: bytes, hot: int | None = None) -> st.SearchStrategy[bytes]:
    """``data`` with one to four byte-level changes (:func:`byte_edits`) made."""
    return byte_edits().map(lambda edits: apply_edits(data, edits, hot))


def files_from(docs: st.SearchStrategy[dict[str, Any]], good: bytes) -> st.SearchStrategy[bytes]:
    """The bytes of TOML files: rendered documents (most), those mutated again as bytes, the
    sound file ``good`` mutated as bytes, and garbage (random bytes, deep nesting, a huge integer)."""
    rendered = st.tuples(docs, st.booleans()).map(lambda a: toml_document(*a).encode())
    garbage = st.one_of(
        st.binary(max_size=200),
        st.text(max_size=100).map(str.encode),
        deep_values().map(lambda v: f"a = {v}\n".encode()),
        st.sampled_from((INT_DIGITS, INT_DIGITS + 1)).map(lambda n: ("a = " + "1" * n).encode()),
        st.just("\ufeffa = 1\n".encode()),
    )
    #: 7 in 10 rendered documents, 1 each the others
    remutated = st.tuples(rendered, byte_edits()).map(lambda a: apply_edits(*a))
    pick = (rendered,) * 7 + (remutated, raw_mutated(good), garbage)
    return st.integers(0, len(pick) - 1).flatmap(lambda i: pick[i])


# --- table files -------------------------------------------------------------------------------


def split_table(data: bytes) -> tuple[dict[str, Any], bytes]:
    """(header, payload) of a sound table file's bytes."""
    (hlen,) = struct.unpack_from("<I", data, 8)
    return json.loads(data[12 : 12 + hlen]), data[12 + hlen :]


def join_table(header_text: bytes, payload: bytes, magic: bytes = b"LOCIRLT\x00") -> bytes:
    return magic + struct.pack("<I", len(header_text)) + header_text + payload


def header_hash(header: dict[str, Any]) -> str:
    """The header hash a writer stores (canonical JSON without the key itself)."""
    body = {k: v for k, v in header.items() if k != "header_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def json_text(v: Any) -> str:
    """``v`` as JSON, with :class:`Raw` pieces as they are (NaN and Infinity as Python writes them)."""
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))}: {json_text(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(json_text(x) for x in v) + "]"
    return json.dumps(v)


#: JSON that no Python value of the header spells
ODD_JSON = (Raw("NaN"), Raw("Infinity"), Raw("-Infinity"), Raw("1e400"), Raw("-1e400"), Raw("1e-400"))


def json_wrong_values() -> st.SearchStrategy[Any]:
    leaf = st.one_of(
        st.sampled_from(EDGE_FLOATS[:-3]),
        st.sampled_from(HUGE_INTS),
        st.integers(),
        st.booleans(),
        st.none(),
        st.text(max_size=12),
        st.sampled_from(ODD_JSON),
    )
    depth = st.sampled_from((10, 500, 1000, 5000, 100_000))
    return st.one_of(
        leaf,
        huge_int_text(),
        depth.map(lambda d: Raw("[" * d + "]" * d)),
        depth.map(lambda d: Raw('{"a": ' * d + "1" + "}" * d)),
        st.lists(leaf, max_size=4),
        st.dictionaries(st.text(max_size=6), leaf, max_size=3),
    )


@dataclass(frozen=True)
class TableCase:
    """How to make a table file from one of the sound ones (:meth:`build`).  Hypothesis keeps
    every value a strategy draws, so the strategy draws this recipe, not 4 MB of file."""

    base: int  # which sound file
    how: str  # "raw", "frame", "payload" or "header"
    edits: tuple[Edit, ...] = ()
    cut: int = 0  # frame: "cut" the file short at this length ...
    hlen: int = 0  # ... or "hlen": state this header length ...
    magic: bytes = b""  # ... or "magic": start with these bytes instead
    frame: str = ""
    header: bytes = b""  # the new header's text

    def build(self, sound: list[bytes]) -> bytes:
        base = sound[self.base]
        _, payload = split_table(base)
        if self.how == "raw":
            return apply_edits(base, list(self.edits), 12 + len(base) - len(payload) + 64)
        if self.how == "frame":
            if self.frame == "cut":
                return base[: self.cut % (len(base) + 2)]
            if self.frame == "hlen":
                return base[:8] + struct.pack("<I", self.hlen) + base[12:]
            return self.magic + base[8:]
        if self.how == "payload":
            header, payload = split_table(base)
            payload = apply_edits(payload, list(self.edits), 64)
            header["sha256"] = hashlib.sha256(payload).hexdigest()
            header["header_sha256"] = header_hash(header)
            return join_table(json.dumps(header, sort_keys=True).encode(), payload)
        return join_table(self.header, payload)


@st.composite
def table_files(draw: st.DrawFn, sound: list[bytes], values: dict[str, st.SearchStrategy[Any]]) -> TableCase:
    """A table file made from one of the ``sound`` files: its header's fields mutated (and
    either hash recomputed over the change, so that the later checks run, or not), its payload
    changed and resealed, its bytes flipped, cut or extended, or its framing broken."""
    i = draw(st.integers(0, len(sound) - 1))
    header, payload = split_table(sound[i])
    size = len(sound[i])
    how = draw(st.sampled_from(("header", "header", "header", "payload", "raw", "raw", "frame")))
    if how in ("raw", "payload"):
        return TableCase(i, how, tuple(draw(byte_edits())))
    if how == "frame":
        head = size - len(payload)
        return TableCase(
            i,
            how,
            cut=draw(st.sampled_from((0, 4, 8, 11, 12, 13, head, size - 1, size + 1))),
            hlen=draw(st.sampled_from((0, 1, size, 2**31, 2**32 - 1, head - 12 + 1))),
            magic=draw(st.sampled_from((b"LOCIRLT\x01", b"locirlt\x00", b""))),
            frame=draw(st.sampled_from(("cut", "hlen", "magic"))),
        )
    # header fields: physical parameters near their bounds, other fields of the wrong type
    for _ in range(draw(st.integers(1, 3))):
        where = header
        keys = sorted(header)
        if draw(st.booleans()) and isinstance(header.get("physical"), dict):
            where, keys = header["physical"], sorted(header["physical"]) + ["physical_typo"]
        key = draw(st.sampled_from(keys))
        action = draw(st.sampled_from(("value", "value", "wrong", "drop", "typo")))
        if action == "value" and key in values:
            where[key] = draw(values[key])
        elif action in ("value", "wrong"):
            where[key] = draw(json_wrong_values())
        elif action == "drop":
            where.pop(key, None)
        else:
            where[draw(typo(key))] = where.pop(key, None)
    seal = draw(st.sampled_from(("reseal", "reseal", "keep", "drop")))
    if seal != "keep":
        header.pop("header_sha256", None)
    text = json_text(header)
    if seal == "reseal":  # the hash of what the loader will parse
        try:
            header["header_sha256"] = header_hash(json.loads(text))
            text = json_text(header)
        except (ValueError, RecursionError):  # no JSON, or too deep to hash
            pass
    data = text.encode()
    if draw(st.integers(0, 9)) == 0:
        data = apply_edits(data, draw(byte_edits()))
    return TableCase(i, how, header=data)
