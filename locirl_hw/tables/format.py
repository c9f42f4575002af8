"""The deployed table file (``.lcrt``): one byte per score, with metadata and a hash.

Layout (all integers little-endian)::

    offset  size  content
    0       8     magic b"LOCIRLT\\x00"
    8       4     header length H (uint32)
    12      H     header: UTF-8 JSON (see below)
    12+H    N*32  scores, uint8, row-major (N = 139,552 situations x 32 behaviours)
    ...     N/8   visited flags, numpy.packbits (big bit order), ceil(N/8) bytes

Header keys: ``format_version`` (1), ``encoding`` (behaviour = 4*offset + speed,
the row order of :mod:`locirl_hw.tables.scores`), ``layout`` (how the objects are encoded,
:data:`locirl_hw.encoding.LAYOUTS`; a file without it is ``table1``), ``situations``,
``behaviours``, ``physical`` and ``learning`` parameters, ``seed``,
``steps_per_layer``, ``created`` (ISO 8601 UTC), ``trainer`` (free-form
statistics), ``sha256`` of everything after the header and ``header_sha256`` of the
header itself (its canonical JSON without this key; files written before it was added
carry none and are checked without it).

:func:`load_tables` refuses, with one :class:`TableFileError` naming the file,
a file that is missing, truncated, corrupted (either hash; a header JSON too deep or
with an integer too long to parse), of another format version or shape, with physical
parameters that are malformed or out of their safe ranges, or learned for physical
parameters the runtime does not have.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import encoding as enc
from ..params import SPEED_LEVELS, PhysicalParams
from .scores import N_SITUATIONS, ScoreTables

MAGIC = b"LOCIRLT\x00"
FORMAT_VERSION = 1
ENCODING = "b=4*offset+speed; rows goal|single(8)|group(3)|final"
#: physical parameters a table is only valid for (sensing and motion geometry); a file learned
#: for a shorter ``comm_range`` than the ring's is valid too: it sees as far as
#: it learned (:attr:`ScoreTables.learned_range`)
COMPATIBILITY_KEYS = ("cycle", "robot_radius", "comm_range", "obstacle_range")
#: of those, the sensing ranges: the situations' encoding does not depend on them (sectors and
#: codes only), so a simulation may run tables learned for other ranges, with a warning
SENSING_KEYS = ("comm_range", "obstacle_range")


class TableFileError(ValueError):
    """A table file that cannot be used; the message names the file and the reason."""


class TableParamsError(TableFileError):
    """A sound table file learned for other physical parameters than the runtime's."""


@dataclass
class TableMeta:
    """The header of a table file."""

    physical: dict[str, Any]
    learning: dict[str, Any]
    seed: int
    steps_per_layer: list[int]
    created: str = ""
    trainer: dict[str, Any] = field(default_factory=dict)
    sha256: str = ""
    format_version: int = FORMAT_VERSION

    @classmethod
    def derived(cls, header: dict[str, Any], trainer: dict[str, Any], created: str = "") -> TableMeta:
        """The metadata of a file made from the one with ``header``: its physical and learning
        parameters, seed and steps kept, ``trainer`` as its trainer section, ``created`` (empty:
        the time it is saved)."""
        return cls(header["physical"], header["learning"], header["seed"], header["steps_per_layer"], created, trainer)


def _payload(tables: ScoreTables) -> bytes:
    q = tables.quantised()
    return q.scores.tobytes() + np.packbits(q.visited).tobytes()


def save_tables(path: str | Path, tables: ScoreTables, meta: TableMeta) -> Path:
    """Quantise and write ``tables`` with ``meta``; returns the path."""
    payload = _payload(tables)
    meta.sha256 = hashlib.sha256(payload).hexdigest()
    meta.created = meta.created or _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    header = {
        "format_version": meta.format_version,
        "encoding": ENCODING,
        "layout": tables.layout,
        "situations": N_SITUATIONS,
        "behaviours": enc.N_BEHAVIOURS,
        "speed_levels": list(SPEED_LEVELS),
        "physical": meta.physical,
        "learning": meta.learning,
        "seed": meta.seed,
        "steps_per_layer": meta.steps_per_layer,
        "created": meta.created,
        "trainer": meta.trainer,
        "sha256": meta.sha256,
    }
    if tables.goal_hysteresis:  # files without it have none
        header["goal_hysteresis"] = tables.goal_hysteresis
    header["header_sha256"] = _header_hash(header)
    raw = json.dumps(header, sort_keys=True).encode()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    with open(tmp, "wb") as f:  # write then rename: a crash never leaves half a table file
        f.write(MAGIC + struct.pack("<I", len(raw)) + raw + payload)
    tmp.replace(p)
    return p


def _header_hash(header: dict[str, Any]) -> str:
    """The hash of a header's canonical JSON, the key ``header_sha256`` left out."""
    body = {k: v for k, v in header.items() if k != "header_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _physical(p: Path, header: dict[str, Any]) -> PhysicalParams:
    """The header's physical parameters, checked as every other source of them is."""
    physical = header.get("physical")
    if not isinstance(physical, dict):
        raise TableFileError(f"{p}: corrupt header: physical: expected an object, got {type(physical).__name__}")
    known = {k: v for k, v in physical.items() if k in PhysicalParams.__dataclass_fields__}
    for k, v in known.items():  # PhysicalParams' finiteness check cannot take such an integer
        if isinstance(v, int) and abs(v) > sys.float_info.max:
            raise TableFileError(f"{p}: corrupt header: params.{k}: an integer too large for a float")
    try:
        return PhysicalParams(**known)
    except (TypeError, ValueError) as exc:
        raise TableFileError(f"{p}: corrupt header: {exc}") from None


def read_header(path: str | Path) -> tuple[dict[str, Any], bytes]:
    """(header, payload) of a table file, with the framing checked."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise TableFileError(f"{p}: cannot read table file: {exc.strerror or exc}") from None
    if len(data) < 12 or data[:8] != MAGIC:
        raise TableFileError(f"{p}: not a locirl table file (bad magic)")
    (hlen,) = struct.unpack_from("<I", data, 8)
    if 12 + hlen > len(data):
        raise TableFileError(f"{p}: truncated table file (header cut short)")
    try:
        header = json.loads(data[12 : 12 + hlen])
    except RecursionError:
        raise TableFileError(f"{p}: corrupt header: nested too deeply") from None
    except ValueError as exc:  # not JSON, not UTF-8, or an integer beyond the int-string conversion limit
        raise TableFileError(f"{p}: corrupt header: {str(exc).split(';')[0]}") from None
    if not isinstance(header, dict):
        raise TableFileError(f"{p}: corrupt header: not an object")
    if "header_sha256" in header:
        try:
            sound = header["header_sha256"] == _header_hash(header)
        except RecursionError:  # parsed, but too deep to write back out
            sound = False
        if not sound:
            raise TableFileError(f"{p}: corrupt header (header_sha256 mismatch)")
    _physical(p, header)
    return header, data[12 + hlen :]


def _mismatches(physical: dict, params: PhysicalParams, keys: tuple[str, ...]) -> dict[str, tuple[Any, float]]:
    out = {}
    for key in keys:
        want = getattr(params, key)
        have = physical.get(key)
        if not isinstance(have, (int, float)) or isinstance(have, bool) or not have > 0:
            out[key] = (have, want)
        elif key == "comm_range" and have < want:
            continue  # learned for a shorter range: the tables are shown only the robots within it
        elif abs(float(have) - want) > 1e-9:
            out[key] = (have, want)
    return out


def param_mismatches(
    path: str | Path, params: PhysicalParams, keys: tuple[str, ...] = COMPATIBILITY_KEYS
) -> dict[str, tuple[Any, float]]:
    """``{key: (the file's value, params' value)}`` for the ``keys`` in which the table file was
    learned for other physical parameters than ``params``."""
    return _mismatches(read_header(Path(path))[0].get("physical", {}), params, keys)


def header_layout(header: dict[str, Any]) -> Any:
    """The layout a header names; files from before layouts are Table 1's."""
    return header.get("layout", enc.TABLE1)


def load_tables(
    path: str | Path, runtime_params: PhysicalParams | None = None, check: tuple[str, ...] = COMPATIBILITY_KEYS
) -> ScoreTables:
    """Load a deployed table file, checking framing, hash, shapes and the parameters ``check``
    (default: all of :data:`COMPATIBILITY_KEYS`) against ``runtime_params``."""
    p = Path(path)
    header, payload = read_header(p)
    if header.get("format_version") != FORMAT_VERSION:
        raise TableFileError(
            f"{p}: format version {header.get('format_version')!r}, this runtime reads {FORMAT_VERSION}"
        )
    if (
        header.get("encoding") != ENCODING
        or header.get("behaviours") != enc.N_BEHAVIOURS
        or header.get("situations") != N_SITUATIONS
    ):
        raise TableFileError(
            f"{p}: incompatible table shape or encoding ({header.get('situations')} x {header.get('behaviours')})"
        )
    layout = header_layout(header)
    if layout not in enc.LAYOUTS:
        raise TableFileError(f"{p}: table layout {layout!r}, this runtime reads {', '.join(map(repr, enc.LAYOUTS))}")
    hysteresis = header.get("goal_hysteresis", 0.0)
    if isinstance(hysteresis, bool) or not isinstance(hysteresis, int | float) or not 0.0 <= hysteresis < 22.5:
        raise TableFileError(f"{p}: goal_hysteresis {hysteresis!r}: degrees from 0 to below 22.5 (half a sector)")
    if header.get("speed_levels") != list(SPEED_LEVELS):
        raise TableFileError(
            f"{p}: learned for speed levels {header.get('speed_levels')}, runtime has {list(SPEED_LEVELS)}"
        )
    n_scores = N_SITUATIONS * enc.N_BEHAVIOURS
    n_visited = (N_SITUATIONS + 7) // 8
    if len(payload) != n_scores + n_visited:
        raise TableFileError(
            f"{p}: truncated or padded table file: {len(payload)} payload bytes, expected {n_scores + n_visited}"
        )
    if hashlib.sha256(payload).hexdigest() != header.get("sha256"):
        raise TableFileError(f"{p}: corrupt table file (sha256 mismatch)")
    mismatched = _mismatches(header.get("physical", {}), runtime_params or PhysicalParams(), check)
    if mismatched:  # the first one names the problem
        key, (have, want) = next(iter(mismatched.items()))
        raise TableParamsError(f"{p}: learned for {key}={have!r}, runtime has {key}={want!r}")
    scores = np.frombuffer(payload, dtype=np.uint8, count=n_scores).reshape(N_SITUATIONS, enc.N_BEHAVIOURS)
    visited = np.unpackbits(np.frombuffer(payload, dtype=np.uint8, offset=n_scores), count=N_SITUATIONS).astype(bool)
    learned = header.get("physical", {}).get("comm_range", 0.0)
    if isinstance(learned, bool) or not isinstance(learned, int | float) or not learned > 0:
        learned = 0.0  # the comm_range check refused such a file unless told not to check it
    return ScoreTables(scores.copy(), visited, layout, float(hysteresis), float(learned))


def learned_behind(header: dict[str, Any]) -> frozenset[str]:
    """The deployment rules a table file's tables were learned behind (its trainer options):
    tables that learned with the shield deciding what is executed rely on it being there, and
    on its ranging if it ranged in training."""
    trainer = header.get("trainer")
    config = trainer.get("config") if isinstance(trainer, dict) else None
    if not isinstance(config, dict) or config.get("shield") is not True:
        return frozenset()
    # a shield that ranged standing robots in training must range them deployed too
    return frozenset({"shield", "ranging"} if config.get("shield_ranging") is True else {"shield"})


def table_layout(path: str | Path) -> str:
    """The layout a table file's header names (``table1`` for a file from before layouts, and
    for an unknown one, which :func:`load_tables` refuses)."""
    layout = header_layout(read_header(path)[0])
    return layout if layout in enc.LAYOUTS else enc.TABLE1


def table_info(path: str | Path) -> dict[str, Any]:
    """Table 1 figures of a table file plus its metadata (``locirl tables info``)."""
    header, _ = read_header(path)
    tables = load_tables(path, _physical(Path(path), header))
    return {"header": header, "visited": int(tables.visited.sum()), "bytes_in_memory": tables.nbytes}
