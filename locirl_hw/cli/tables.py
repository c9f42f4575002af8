"""``locirl tables info``: the paper's Table 1 figures and the metadata of a table file
(``locirl tables search``: :mod:`locirl_hw.cli.tables_search`)."""

from __future__ import annotations

import argparse
from typing import Any

from .. import encoding as enc
from ..resources import default_tables
from .common import UsageError


def add_parser(sub: Any) -> None:
    tb = sub.add_parser("tables", help="inspect table files")
    tsub = tb.add_subparsers(dest="tables_command", required=True)
    ti = tsub.add_parser("info", help="Table 1 figures and metadata of a table file")
    ti.add_argument("path", nargs="?", default=str(default_tables()))
    ti.set_defaults(func=run)
    from . import tables_search

    tables_search.add_parser(tsub)


def run(args: argparse.Namespace) -> int:
    from ..tables.format import TableFileError, table_info

    try:
        info = table_info(args.path)
    except TableFileError as exc:
        raise UsageError(str(exc)) from None
    print(format_table1(info))
    return 0


def format_table1(info: dict[str, Any]) -> str:
    """The paper's Table 1 computed from the encoding, with a table file's metadata."""
    from ..tables.format import header_layout

    rows = []
    total_sit = 0
    for name, ctrls, per in enc.layer_sizes():
        sit = ctrls * per
        total_sit += sit
        rows.append(
            f"{name:<15} {ctrls:>11} {per:>16,} {sit:>12,} {sit * enc.N_BEHAVIOURS:>12,} {sit * enc.N_BEHAVIOURS:>12,}"
        )
    flat = enc.flat_situations()
    h = info["header"]
    lines = [
        f"{'layer':<15} {'controllers':>11} {'situations/ctrl':>16} {'situations':>12} {'scores':>12} {'bytes':>12}",
        *rows,
        f"{'total':<15} {'':>11} {'':>16} {total_sit:>12,} {total_sit * 32:>12,} {total_sit * 32:>12,}",
        f"{'flat (1 table)':<15} {1:>11} {flat:>16.3e} {flat:>12.3e} {flat * 32:>12.3e} {flat * 32:>12.3e}",
        f"layered / flat: {total_sit * 32 / (flat * 32):.2e} of the memory",
        "",
        f"format version {h.get('format_version')}, layout {header_layout(h)}, "
        f"goal hysteresis {h.get('goal_hysteresis', 0)} deg, created {h.get('created')}, "
        f"seed {h.get('seed')}, steps per layer {h.get('steps_per_layer')}",
        f"learned for a ring range (comm_range) of {h.get('physical', {}).get('comm_range')} m: on a ring that "
        "reaches farther the tables are shown only the robots the ranging places within it",
        f"visited situations: {info['visited']:,} of {total_sit:,}; deployed in memory: "
        f"{info['bytes_in_memory']:,} bytes (a byte per score, a bit per situation)",
        f"sha256 {h.get('sha256')}",
    ]
    return "\n".join(lines)
