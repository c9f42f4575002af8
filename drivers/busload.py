"""Bus load of one robot from the DBC's cycle times, with worst-case bit stuffing.

A classic CAN data frame with an 11-bit identifier and ``n`` data bytes has
``44 + 8n`` bits from start of frame to end of frame, plus 3 bits of
interframe space.  Stuffing inserts one bit after 5 equal bits in the 34 + 8n
bits from SOF to the end of the CRC; the worst case is
``floor((34 + 8n - 1) / 4)`` stuff bits (Davis, Burns, Bril, Lukkien: "CAN
schedulability analysis: refuted, revisited and revised", 2007), 135 bits for
a DLC-8 frame against 111 without stuffing.
"""

from __future__ import annotations

from dataclasses import dataclass

from .codec import FRAME_LENGTH, Protocol
from .secoc import AUTH_PREFIX

INTERFRAME_SPACE = 3


def frame_bits(dlc: int, *, worst_case_stuffing: bool = True) -> int:
    """Bits one 11-bit-ID classic frame occupies on the bus, interframe space included."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC is 0..8, got {dlc}")
    bits = 44 + 8 * dlc + INTERFRAME_SPACE
    if worst_case_stuffing:
        bits += (34 + 8 * dlc - 1) // 4
    return bits


@dataclass(frozen=True)
class MessageLoad:
    """One message's share of the load."""

    name: str
    frame_id: int
    period: float | None  # s; None = event
    frames_per_cycle: float
    bits_per_second: float


def robot_load(
    protocol: Protocol,
    *,
    cycle: float = 0.2,
    events_per_cycle: dict[str, float] | None = None,
    worst_case_stuffing: bool = True,
    secoc: bool = False,
) -> list[MessageLoad]:
    """Load per message for one robot: cyclic messages at their DBC period.

    Event-driven messages count as ``events_per_cycle[name]`` frames per
    cycle (default 0).  With ``secoc`` every secured message's authenticator
    (``SECOC_<name>``, :mod:`drivers.secoc`) counts as many frames as it; without, none.
    """
    events_per_cycle = events_per_cycle or {}

    def frames(name: str, period: float | None) -> float:
        return cycle / period if period is not None else events_per_cycle.get(name, 0.0)

    loads = []
    for spec in protocol.specs:
        if spec.name.startswith(AUTH_PREFIX):
            secured = protocol.spec(spec.name[len(AUTH_PREFIX) :])
            per_cycle = frames(secured.name, secured.period) if secoc else 0.0
        else:
            per_cycle = frames(spec.name, spec.period)
        bits = frame_bits(FRAME_LENGTH, worst_case_stuffing=worst_case_stuffing)
        loads.append(MessageLoad(spec.name, spec.frame_id, spec.period, per_cycle, per_cycle * bits / cycle))
    return loads


def total_bits_per_second(loads: list[MessageLoad]) -> float:
    """Sum of a load table."""
    return sum(m.bits_per_second for m in loads)
