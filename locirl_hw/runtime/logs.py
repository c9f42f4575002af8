"""Structured logs of the daemon: one JSON object per line.

Records are written for events only - startup, every lifecycle state change,
every fault raised and cleared, recoveries from FAULT, goals, shutdown - plus a
periodic summary (timing, E2E, watchdog and lifecycle counters, pose); never one
line per cycle at the default level
(``debug`` adds a record per cycle).  Each line has ``ts`` (wall clock, ISO
8601 UTC), ``level``, ``logger``, ``event``, ``robot`` and the event's fields.

Each daemon logs through its own :class:`logging.Logger`
(``locirl.runtime.robot<id>``).  With ``log = "-"`` or a path the daemon
attaches its own JSON handler to that logger (and does not propagate, so a
host application's root handlers do not print the lines twice); with
``log = None`` (``""`` in a file) it attaches nothing and the records go to
whatever the embedding process configured.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import math
import sys
from pathlib import Path
from typing import Any

__all__ = ["JsonFormatter", "open_logger", "close_logger", "event"]

_RESERVED = set(logging.LogRecord("x", 0, "x", 0, "x", None, None).__dict__) | {"message", "asctime"}


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "name") and hasattr(value, "value"):  # enums
        return value.name
    return value


class JsonFormatter(logging.Formatter):
    """``{"ts", "level", "logger", "event", ...fields}`` on one line."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": _dt.datetime.fromtimestamp(record.created, _dt.UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "event": getattr(record, "event", None) or record.getMessage(),
        }
        for k, v in record.__dict__.items():
            if k not in _RESERVED and k != "event":
                out[k] = _jsonable(v)
        if record.exc_info:
            out["exception"] = self.formatException(record.exc_info)
        return json.dumps(out, separators=(",", ":"), default=str)


class CountingFileHandler(logging.FileHandler):
    """A log file that counts the records it could not write (a full disk, a removed mount)
    and says so once on stderr, instead of a traceback per record."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.failed_records = 0

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 - logging's name
        self._failed(sys.exc_info()[1])

    def flush(self) -> None:
        try:
            super().flush()
        except OSError as exc:  # what was buffered is lost; said once, never raised into the loop
            self._failed(exc)

    def close(self) -> None:
        try:
            super().close()
        except OSError as exc:  # closing flushes what was left
            self._failed(exc)

    def _failed(self, exc: BaseException | None) -> None:
        self.failed_records += 1
        if self.failed_records == 1:
            print(
                f"locirl: cannot write the log {self.baseFilename}: {exc}; later records are lost "
                "(counted as log_write_errors in the summary)",
                file=sys.stderr,
            )


def open_logger(name: str, target: str | None, level: str) -> tuple[logging.Logger, logging.Handler | None]:
    """The daemon's logger, with its own JSON handler for ``target`` ('-', a path, or None).

    :raises OSError: the log file cannot be opened (a directory, no permission).
    """
    logger = logging.getLogger(name)
    logger.setLevel(getattr(logging, level.upper()))
    if target is None:
        return logger, None
    if target == "-":
        handler: logging.Handler = logging.StreamHandler(sys.stderr)
    else:
        path = Path(target)
        if path.is_dir():
            raise IsADirectoryError(21, "is a directory", str(path))
        path.parent.mkdir(parents=True, exist_ok=True)
        handler = CountingFileHandler(path, encoding="utf-8")
    handler.setFormatter(JsonFormatter())
    logger.addHandler(handler)
    logger.propagate = False
    return logger, handler


def close_logger(logger: logging.Logger, handler: logging.Handler | None) -> None:
    """Flush and detach the daemon's own handler."""
    if handler is None:
        return
    handler.flush()
    logger.removeHandler(handler)
    handler.close()
    logger.propagate = True


def event(logger: logging.Logger, level: int, name: str, **fields: Any) -> None:
    """Log one structured record ``name`` with ``fields`` (cheap when the level is off)."""
    if logger.isEnabledFor(level):
        extra = {(f"{k}_" if k in _RESERVED else k): v for k, v in fields.items()}
        # the plain message (for handlers that are not ours): "event k=v ..." with scalars only
        text = " ".join(
            [name] + [f"{k}={v}" for k, v in fields.items() if isinstance(v, (str, int, float, bool)) or v is None]
        )
        logger.log(level, "%s", text, extra={"event": name, **extra})
