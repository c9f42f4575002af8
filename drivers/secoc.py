"""Authenticated frames, AUTOSAR SecOC style, for classic CAN (the ``[secoc]`` option).

E2E (:mod:`drivers.e2e`) finds corruption, loss and repetition, but anyone on the bus can
compute a CRC and count: a forged wheel command, goal or SYNC passes it.  With SecOC on, every
frame of a :data:`SECURED` message is followed by its authenticator frame ``SECOC_<name>``
(``robot.dbc``; identifier = the secured one + :data:`AUTH_ID_OFFSET`, so it arbitrates right
behind its frame), 8 bytes, Intel order:

* bytes 0-3: the **freshness value**, a 32-bit counter per secured message, strictly
  increasing per transmission (sent in full: a receiver that just started needs no
  synchronisation message);
* bytes 4-7: the **MAC**, AES-128-CMAC (the ``cryptography`` package) over the secured
  identifier (2 bytes), the secured frame's 8 data bytes and the freshness value (4 bytes),
  truncated to its first 4 bytes (SecOC profile 1 truncates to 3).

A receiver (:class:`SecOCGate`) holds each secured frame until an authenticator arrives whose
freshness value is newer than the last one it accepted for that message and whose MAC fits
one of the frames held; only then does the frame go on to the drivers (and to E2E).  A frame
that is never authenticated is never used; a replayed authenticator is stale; a forged one
fails its MAC.  Each is counted (:class:`SecOCCounters`).

The sender's freshness values survive a restart through :class:`FreshnessStore`: a file that
reserves values ahead in blocks (written atomically before a block is used), so a restarted
sender never reuses one.  One 128-bit key per robot bus, from the robot config, shared by the
nodes of that bus.  Known limit: a receiver keeps its last accepted values in memory, so right
after a receiver restarts, one recorded frame newer than nothing it remembers can be replayed
once before the real sender's next frame supersedes it.
"""

from __future__ import annotations

import hmac
import json
import os
import struct
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Final

import can

from .errors import ConfigError, TransportError

#: the messages that are authenticated with SecOC on: every one that moves the robot, feeds a
#: decision or sets the time (heartbeats, EMCY and STATUS_RUNTIME only report)
SECURED: Final = (
    "SYNC",
    "LOCISS_ReportA",
    "LOCISS_ReportB",
    "BASE_Encoders",
    "BASE_Status",
    "LOCISS_Config",
    "BASE_WheelCmd",
    "GOAL_Set",
    "GOAL_Clear",
)
AUTH_PREFIX: Final = "SECOC_"
#: authenticator identifier = secured identifier + this
AUTH_ID_OFFSET: Final = 0x10
KEY_BYTES: Final = 16
MAC_BYTES: Final = 4
FRESHNESS_MAX: Final = (1 << 32) - 1
#: secured frames of one message a gate holds at most while waiting for their authenticator
HELD_FRAMES: Final = 4
#: s a held frame waits for its authenticator (sent right behind it) before it is dropped
HOLD_TIMEOUT: Final = 0.1
_FV: Final = struct.Struct("<I")
_ID: Final = struct.Struct("<H")


def auth_name(name: str) -> str:
    """The authenticator message of secured message ``name``."""
    return AUTH_PREFIX + name


def parse_key(text: str) -> bytes:
    """A 128-bit key from 32 hex digits (refuses any other length and the all-zero key)."""
    if not isinstance(text, str):
        raise ConfigError(f"a SecOC key is 32 hex digits, got {type(text).__name__}")
    digits = text.strip().lower().removeprefix("0x")
    try:
        key = bytes.fromhex(digits)
    except ValueError:
        raise ConfigError("a SecOC key is 32 hex digits (0-9, a-f)") from None
    if len(key) != KEY_BYTES:
        raise ConfigError(f"a SecOC key is 32 hex digits (128 bits), got {len(digits)}")
    if not any(key):
        raise ConfigError(
            "the all-zero SecOC key is refused: make one with python -c 'import secrets; print(secrets.token_hex(16))'"
        )
    return key


class Mac:
    """Truncated AES-128-CMAC under one key."""

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise ConfigError(f"a SecOC key has {KEY_BYTES} bytes, got {len(key)}")
        from cryptography.hazmat.primitives import cmac
        from cryptography.hazmat.primitives.ciphers import algorithms

        # the key schedule once; each MAC starts from a copy
        self._base = cmac.CMAC(algorithms.AES(key))

    def __call__(self, frame_id: int, data: bytes | bytearray, freshness: int) -> bytes:
        c = self._base.copy()
        c.update(_ID.pack(frame_id) + bytes(data) + _FV.pack(freshness))
        return c.finalize()[:MAC_BYTES]


@dataclass(frozen=True)
class SecuredIds:
    """Secured identifier <-> authenticator identifier of the robot bus."""

    names: dict[int, str]  # secured frame ID -> message name
    auth_of: dict[int, int]  # authenticator ID -> secured frame ID

    @classmethod
    def of(cls, protocol: Any, names: Iterable[str] = SECURED) -> SecuredIds:
        """From the DBC (``drivers.codec.Protocol``): each secured message and its authenticator."""
        ids: dict[int, str] = {}
        auth: dict[int, int] = {}
        for name in names:
            fid = protocol.spec(name).frame_id
            aid = protocol.spec(auth_name(name)).frame_id
            if aid != fid + AUTH_ID_OFFSET:
                raise ConfigError(f"{auth_name(name)} must have ID 0x{fid + AUTH_ID_OFFSET:03X}, has 0x{aid:03X}")
            ids[fid] = name
            auth[aid] = fid
        return cls(ids, auth)


class FreshnessStore:
    """A sender's freshness values, one counter per secured message, never reused.

    With a ``path`` the counters survive a restart: the file holds, per message, a value no
    transmission has reached yet; a block of ``block`` values is reserved (the file rewritten
    atomically and synced) before it is used, and a restart starts at the reservation.  Without
    one (a simulator's devices, tests) the counters start at 1 in memory.
    """

    MAX_FILE_BYTES: Final = 64 * 1024

    def __init__(self, path: str | Path | None = None, *, block: int = 1024) -> None:
        if block < 1:
            raise ConfigError("freshness block must be >= 1")
        self.path = None if path is None else Path(path)
        self.block = block
        self._next: dict[str, int] = {}
        self._reserved: dict[str, int] = {}
        if self.path is not None:
            self._reserved = self._load(self.path)
            self._next = dict(self._reserved)

    @staticmethod
    def _load(path: Path) -> dict[str, int]:
        if not path.exists():
            return {}
        if not path.is_file():
            raise ConfigError(f"SecOC freshness file {path} is not a regular file")
        try:
            if path.stat().st_size > FreshnessStore.MAX_FILE_BYTES:
                raise ConfigError(f"SecOC freshness file {path} is larger than {FreshnessStore.MAX_FILE_BYTES} bytes")
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(
                f"SecOC freshness file {path} cannot be read ({exc}); receivers refuse reused values, "
                "so it is not replaced silently: restore it, or rotate the key and remove it"
            ) from None
        reserved = data.get("reserved") if isinstance(data, dict) else None
        if not isinstance(reserved, dict) or not all(
            isinstance(k, str) and type(v) is int and 1 <= v <= FRESHNESS_MAX + 1 for k, v in reserved.items()
        ):
            raise ConfigError(f"SecOC freshness file {path}: expected {{'reserved': {{message: 1..2**32}}}}")
        return dict(reserved)

    def _save(self) -> None:
        assert self.path is not None
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump({"reserved": self._reserved}, f, sort_keys=True)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            # the frame then goes out without its authenticator, and receivers never use it
            raise TransportError(f"cannot write the SecOC freshness file {self.path}: {exc}") from None

    def next(self, name: str) -> int:
        """The freshness value for the next transmission of ``name`` (then advances).

        :raises TransportError: the 32-bit values are used up (rotate the key), or the
            reservation cannot be written; the frame must then go out unauthenticated.
        """
        value = self._next.get(name, 1)
        if value > FRESHNESS_MAX:
            raise TransportError(f"SecOC freshness values of {name} are used up: rotate the key")
        if self.path is not None and value >= self._reserved.get(name, 1):
            self._reserved[name] = min(value + self.block, FRESHNESS_MAX + 1)
            self._save()
        self._next[name] = value + 1
        return value


class SecOCSigner:
    """Sender side: the authenticator frame of each secured frame a node sends."""

    def __init__(self, protocol: Any, key: bytes, store: FreshnessStore | None = None) -> None:
        self.ids = SecuredIds.of(protocol)
        self.mac = Mac(key)
        self.store = store if store is not None else FreshnessStore()
        self.signed = 0

    def authenticator(self, msg: can.Message) -> can.Message | None:
        """The frame that authenticates ``msg``, or None if its message is not secured."""
        fid = msg.arbitration_id
        name = self.ids.names.get(fid)
        if name is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return None
        fv = self.store.next(name)
        self.signed += 1
        data = _FV.pack(fv) + self.mac(fid, msg.data, fv)
        return can.Message(arbitration_id=fid + AUTH_ID_OFFSET, data=data, is_extended_id=False, dlc=8)


class SecuredSink:
    """A frame sink that follows every secured frame with its authenticator (a ``FrameSink``)."""

    def __init__(self, sink: Any, signer: SecOCSigner) -> None:
        self.sink = sink
        self.signer = signer

    def send(self, msg: can.Message, /) -> Any:
        result = self.sink.send(msg)
        if result is False:
            return result
        auth = self.signer.authenticator(msg)
        if auth is None:
            return result
        # the frame is useless without its authenticator: a failure of the second is the send's
        return self.sink.send(auth)


@dataclass
class SecOCCounters:
    """What a gate did with secured traffic (telemetry, the run summary)."""

    verified: int = 0
    #: an authenticator whose MAC fits none of the frames held (forged, or for a lost frame)
    mac_failures: int = 0
    #: an authenticator whose freshness value is not newer than the last accepted (a replay)
    stale: int = 0
    #: secured frames dropped without an authenticator (pushed out of the hold, or left over)
    unauthenticated: int = 0
    #: authenticators of the wrong length
    malformed: int = 0

    def rejected(self) -> int:
        """Everything refused (a rise means someone sends what the key did not sign, or
        authenticators are lost)."""
        return self.mac_failures + self.stale + self.malformed + self.unauthenticated

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class SecOCGate:
    """Receiver side: secured frames pass only with a fresh authenticator whose MAC fits.

    :meth:`admit` takes every frame from the bus and returns the frames to process now:
    an unsecured frame at once, a secured one when its authenticator arrives (up to
    :data:`HELD_FRAMES` of one message are held, so frames injected between a frame and its
    authenticator cannot push the genuine one out), nothing for an authenticator.
    """

    def __init__(
        self,
        protocol: Any,
        key: bytes,
        *,
        exclude: Iterable[str] = (),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        ids = SecuredIds.of(protocol)
        self.clock = clock
        skip = {protocol.spec(n).frame_id for n in exclude}
        self.names = {fid: n for fid, n in ids.names.items() if fid not in skip}
        self.auth_of = {aid: fid for aid, fid in ids.auth_of.items() if fid not in skip}
        self.mac = Mac(key)
        self.counters = SecOCCounters()
        #: the secured message (frame ID) of the latest refusal, None before any
        self.last_refused: int | None = None
        #: per secured message, the frames waiting for their authenticator, with their arrival
        self._held: dict[int, deque[tuple[can.Message, float]]] = {fid: deque() for fid in self.names}
        self._n_held = 0
        self._last: dict[int, int] = dict.fromkeys(self.names, 0)

    def expire(self, now: float | None = None) -> int:
        """Drop held frames whose authenticator is more than :data:`HOLD_TIMEOUT` late (a frame
        sent without one: forged, or its authenticator lost); returns how many."""
        if not self._n_held:
            return 0
        now = self.clock() if now is None else now
        dropped = 0
        for fid, held in self._held.items():
            while held and now - held[0][1] > HOLD_TIMEOUT:
                held.popleft()
                dropped += 1
                self.last_refused = fid
        self._n_held -= dropped
        self.counters.unauthenticated += dropped
        return dropped

    def admit(self, msg: can.Message) -> tuple[can.Message, ...]:
        """The frames that may go on after ``msg`` arrived (see the class doc)."""
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return (msg,)
        fid = msg.arbitration_id
        held = self._held.get(fid)
        if held is not None:
            if len(held) >= HELD_FRAMES:
                held.popleft()
                self._n_held -= 1
                self.counters.unauthenticated += 1
            held.append((msg, self.clock()))
            self._n_held += 1
            return ()
        target = self.auth_of.get(fid)
        if target is None:
            return (msg,)
        c = self.counters
        if len(msg.data) != 8:
            c.malformed += 1
            self.last_refused = target
            return ()
        fv = _FV.unpack_from(msg.data)[0]
        if fv <= self._last[target]:
            c.stale += 1
            self.last_refused = target
            return ()
        tag = bytes(msg.data[4:8])
        held = self._held[target]
        for i in range(len(held) - 1, -1, -1):  # newest first: the authenticator follows its frame
            frame = held[i][0]
            if hmac.compare_digest(self.mac(target, frame.data, fv), tag):
                self._last[target] = fv
                c.verified += 1
                # older frames of the message were not authenticated in time: never used
                c.unauthenticated += i
                for _ in range(i + 1):
                    held.popleft()
                self._n_held -= i + 1
                return (frame,)
        c.mac_failures += 1
        self.last_refused = target
        return ()

    def admit_all(self, msgs: Iterable[can.Message]) -> list[can.Message]:
        """:meth:`admit` over a batch, in order, then :meth:`expire`."""
        out: list[can.Message] = []
        for msg in msgs:
            out.extend(self.admit(msg))
        self.expire()
        return out
