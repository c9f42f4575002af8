"""The typed-TOML validator: fields, bounds, messages, and reading a file."""

from __future__ import annotations

import math
import os

import pytest

from locirl_hw.runtime import RobotConfigError, load_config
from locirl_hw.toml_schema import MAX_FILE_BYTES, Checker, Field, Kind, Schema, read_toml
from sim_bus.scenario import ScenarioError, load_scenario


class Bad(ValueError):
    pass


CK = Checker("f.toml", Bad)


def message(field: Field, value, **kw) -> str:
    with pytest.raises(Bad) as info:
        CK.check(field, value, **kw)
    return str(info.value)


@pytest.mark.parametrize(
    "field, value, text",
    [
        (Field("n", Kind.INT, minimum=1, maximum=63), 64, "f.toml: n: expected an integer in 1..63, got 64"),
        (Field("n", Kind.INT, minimum=1, maximum=63), True, "f.toml: n: expected an integer, got bool True"),
        (Field("n", Kind.INT, minimum=0, min_exclusive=True), 0, "f.toml: n: expected an integer > 0, got 0"),
        (Field("x", Kind.NUMBER, minimum=0, min_exclusive=True), 0, "f.toml: x: must be > 0, got 0"),
        (Field("x", Kind.NUMBER, minimum=0.0), -0.5, "f.toml: x: must be >= 0.0, got -0.5"),
        (Field("x", Kind.NUMBER, maximum=1, max_exclusive=True), 1.0, "f.toml: x: must be < 1, got 1.0"),
        (Field("x", Kind.NUMBER, maximum=2.5), 3, "f.toml: x: must be <= 2.5, got 3"),
        (Field("x", Kind.FLOAT), math.nan, "f.toml: x: must be finite, got nan"),
        (Field("x", Kind.FLOAT), -math.inf, "f.toml: x: must be finite, got -inf"),
        (Field("x", Kind.FLOAT), "1", "f.toml: x: expected a number, got str '1'"),
        (Field("p", Kind.POINT), [1.0], "f.toml: p: expected a point [x, y], got [1.0]"),
        (Field("p", Kind.POINT), [1.0, math.inf], "f.toml: p[1]: must be finite, got inf"),
        # an integer no float holds: refused as the non-finite number it would become
        (
            Field("x", Kind.NUMBER),
            10**400,
            "f.toml: x: must be finite, got 10000000000000000000...0000000000 (401 characters)",
        ),
        (
            Field("p", Kind.POINT),
            [0, -(10**400)],
            "f.toml: p[1]: must be finite, got -1000000000000000000...0000000000 (402 characters)",
        ),
        (
            Field("m", Kind.STR, choices=("lockstep", "realtime")),
            "lockstop",
            "f.toml: m: expected one of lockstep, realtime, got 'lockstop' (did you mean 'lockstep'?)",
        ),
        (Field("s", Kind.STR, nonempty=True, expect="a path"), "", "f.toml: s: expected a path, got ''"),
        (Field("b", Kind.BOOL), 1, "f.toml: b: expected true or false, got int 1"),
        (Field("t", Kind.TABLE), 3, "f.toml: t: expected a table ([t]), got int"),
        (Field("t", Kind.TABLES), {}, "f.toml: t: expected an array of tables ([[t]]), got dict"),
    ],
)
def test_each_mistake_has_one_message(field, value, text):
    assert message(field, value) == text


def test_values_come_back_as_their_kind():
    assert CK.check(Field("p", Kind.POINT), [1, 2]) == (1.0, 2.0)
    assert type(CK.check(Field("x", Kind.FLOAT), 3)) is float
    assert type(CK.check(Field("x", Kind.NUMBER), 3)) is int
    assert CK.check(Field("g", Kind.POINT, nullable=True), None) is None
    assert CK.check(Field("n", Kind.INT, minimum=1, maximum=3), 9, bounds=False) == 9
    assert CK.get({}, Field("h", Kind.FLOAT, default=0.0), "robots[0]") == 0.0
    assert "robots[0].h: must be finite" in message(Field("h", Kind.FLOAT), math.nan, key="robots[0].h")


def test_keys_unknown_and_missing():
    schema = Schema((Field("duration", Kind.FLOAT, required=True), Field("name", Kind.STR, required=True)))
    with pytest.raises(
        Bad,
        match=r"^f.toml: params.duraton: unknown key \(did you mean 'duration'\?\); "
        r"allowed: duration, name$",
    ):
        CK.keys({"duraton": 1}, schema, "params")
    with pytest.raises(Bad, match=r"^f.toml: duration: missing required key$"):
        CK.keys({"name": "x"}, schema)
    with pytest.raises(ValueError):
        Schema((Field("a", Kind.INT), Field("a", Kind.INT)))


def test_bounds_must_be_finite_and_ordered():
    with pytest.raises(ValueError):
        Field("x", Kind.NUMBER, maximum=math.inf)
    with pytest.raises(ValueError):
        Field("x", Kind.NUMBER, minimum=2, maximum=1)


def test_read_toml_refuses_what_is_not_a_small_utf8_file(tmp_path):
    with pytest.raises(Bad, match=r": cannot read: not a regular file$"):
        read_toml(tmp_path, Bad)
    big = tmp_path / "big.toml"
    big.write_bytes(b"# " + b"x" * MAX_FILE_BYTES + b"\n")
    with pytest.raises(Bad, match=rf"^{big}: cannot read: larger than {MAX_FILE_BYTES} bytes$"):
        read_toml(big, Bad)
    latin = tmp_path / "latin.toml"
    latin.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    with pytest.raises(Bad, match=rf"^{latin}: cannot read: not UTF-8 text \(byte 11\)$"):
        read_toml(latin, Bad)
    crlf = tmp_path / "crlf.toml"
    crlf.write_bytes(b'a = 1\r\nb = """x\r\ny"""\r\n')
    assert read_toml(crlf, Bad) == {"a": 1, "b": "x\ny"}


@pytest.mark.parametrize(
    "text, reason",
    [
        ("a = " + "[" * 5000 + "]" * 5000, "arrays or inline tables nested too deeply"),
        ("a = " + "{b = " * 3000 + "1" + "}" * 3000, "arrays or inline tables nested too deeply"),
        ("a = " + "1" * 5000, "Exceeds the limit (4300 digits) for integer string conversion: value has 5000 digits"),
    ],
)
def test_read_toml_refuses_what_the_parser_cannot_hold(tmp_path, text, reason):
    """Nesting beyond the parser's recursion and integers beyond Python's conversion limit are
    refused as any invalid TOML is, not with the parser's own exception."""
    p = tmp_path / "deep.toml"
    p.write_text(text)
    with pytest.raises(Bad) as info:
        read_toml(p, Bad)
    assert str(info.value) == f"{p}: not valid TOML: {reason}"


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "robot.toml"
    os.mkfifo(fifo)
    with pytest.raises(RobotConfigError, match="not a regular file"):
        load_config(fifo)
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario(fifo)
