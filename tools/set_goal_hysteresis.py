"""Write a copy of a table file with another goal hysteresis (its scores and metadata kept).

The goal hysteresis (``goal_hysteresis`` in the header, degrees) says how far past a sector
boundary the goal's bearing must go before layer 1's goal sector changes; every controller
applies the file's value.  Tables learned without it can be deployed with it: this writes
such a file, and records in the header's ``trainer`` section that the value was set after
training, and from which file's payload.

    .venv/bin/python tools/set_goal_hysteresis.py IN.lcrt OUT.lcrt --degrees 20
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from locirl_hw.tables.format import TableFileError, TableMeta, load_tables, read_header, save_tables  # noqa: E402
from locirl_hw.tables.scores import ScoreTables  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("source")
    ap.add_argument("out")
    ap.add_argument("--degrees", type=float, required=True, help="goal hysteresis, 0 to below 22.5")
    args = ap.parse_args()
    if not 0.0 <= args.degrees < 22.5:
        ap.error(f"--degrees must be in [0, 22.5), got {args.degrees}")
    try:
        tables = load_tables(args.source, check=())
        header, _ = read_header(args.source)
    except TableFileError as exc:
        ap.error(str(exc))
    trainer = dict(header.get("trainer", {}))
    trainer["goal_hysteresis_set_after_training"] = {"degrees": args.degrees, "payload_sha256": header["sha256"]}
    meta = TableMeta.derived(header, trainer, header["created"])
    out = save_tables(args.out, ScoreTables(tables.scores, tables.visited, tables.layout, args.degrees), meta)
    print(f"wrote {out}: layout {tables.layout}, goal hysteresis {args.degrees:g} deg, payload as {args.source}")


if __name__ == "__main__":
    main()
