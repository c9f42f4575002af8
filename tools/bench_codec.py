"""Benchmark of the robot-bus codec: encode+decode per frame against bare cantools; bus load.

Codec (ours), per frame: ``Codec.encode(record, counter)`` (record -> signal
dict -> range checks -> cantools -> alive counter + CRC-8 -> ``can.Message``)
plus ``FrameReceiver.receive(msg, now)`` (length + CRC check -> cantools ->
range checks -> record -> counter check -> E2E window state machine).

Bare cantools, per frame: ``Message.encode(signals)`` plus
``Message.decode(data)`` with cantools' defaults (strict range checks on
encode, named values decoded) - what a project without a codec layer writes.
Both see the same content; bare cantools does no E2E and builds no records.

Both are timed in the same run, interleaved (ours, bare, ours, bare...), best
of 7 repeats because the machine is shared; the ratio is ours / bare.  Figures
are never asserted by the tests (only the bus load, which is arithmetic).

Bus load: one robot's frames in one 200 ms control cycle, at the DBC's
cycle times, with worst-case bit stuffing, against 500 kbit/s and 1 Mbit/s;
a second line adds a burst of events (an EMCY per node and a goal command,
sent twice) in the same cycle.

Usage: ``python tools/bench_codec.py [--quick] [--out PATH]``.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402
import cantools  # noqa: E402

from drivers.busload import frame_bits, robot_load, total_bits_per_second  # noqa: E402
from drivers.codec import Codec, Protocol  # noqa: E402
from drivers.endpoint import FrameReceiver  # noqa: E402
from drivers.messages import (  # noqa: E402
    BaseFault,
    BaseState,
    BaseStatus,
    EmcyCode,
    Emergency,
    EncoderSample,
    GoalClear,
    GoalSet,
    GoalState,
    Heartbeat,
    LocissConfig,
    LocissReport,
    NodeId,
    RuntimeFault,
    RuntimeState,
    RuntimeStatus,
    Sync,
    WheelCommand,
)
from locirl_hw.observation import NOTHING, ChannelReport, Reception  # noqa: E402

CYCLE = 0.2
BUS_RATES = (500_000, 1_000_000)
TARGET_RATIO = 2.0
TARGET_LOAD_500K = 0.10

WINDOW = (
    ChannelReport(Reception.ROBOT, 3, 7, 2),
    NOTHING,
    ChannelReport(Reception.OBSTACLE, 7, 2, 1),
    NOTHING,
    NOTHING,
    ChannelReport(Reception.ROBOT, 12, 0, 3),
    NOTHING,
    NOTHING,
)
RECORDS = {
    "SYNC": Sync(1234, 0.05),
    "EMCY_BASE": Emergency(NodeId.BASE, EmcyCode.OVERCURRENT, 0x03, 0b001),
    "LOCISS_ReportA": LocissReport.split(5, WINDOW)[0],
    "LOCISS_ReportB": LocissReport.split(5, WINDOW)[1],
    "LOCISS_Config": LocissConfig(7, 3, 2, True),
    "BASE_WheelCmd": WheelCommand((4.33, -8.66, 4.33)),
    "BASE_Encoders": EncoderSample((1024, 3071, 2048)),
    "BASE_Status": BaseStatus(BaseState.ENABLED, BaseFault.NONE, 3, 24.1, 38, 0),
    "HEARTBEAT_RUNTIME": Heartbeat(RuntimeState.ACTIVE, 4711, 13, 3, 2, GoalState.ACTIVE, 1),
    "STATUS_RUNTIME": RuntimeStatus(RuntimeFault.ENCODERS_STALE, 3, 1, 1, 27, 0),
    "GOAL_Set": GoalSet(1, 4.0, -1.5),
    "GOAL_Clear": GoalClear(1),
}


def _timed(fn, number: int) -> float:
    start = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - start) / number * 1e6


def bench_message(codec: Codec, name: str, number: int, repeats: int) -> tuple[float, float]:
    """(ours, bare) microseconds per encode+decode of one frame of message ``name``."""
    record = RECORDS[name]
    spec = codec.protocol.spec(name)
    dbc = codec.protocol.database.get_message_by_name(name)
    receiver = FrameReceiver(codec, (name,))
    # the signal values bare cantools gets: exactly what our encoder hands it
    signals = dbc.decode(codec.encode(record).data, decode_choices=False)
    state = {"counter": 0, "now": 0.0}
    period = spec.period or 0.1

    def ours() -> None:
        c = state["counter"]
        msg = codec.encode(record, c)
        state["counter"] = (c + 1) % 15
        state["now"] += period
        receiver.receive(msg, state["now"])

    def bare() -> None:
        dbc.decode(dbc.encode(signals))

    ours()
    bare()
    ours_times, bare_times = [], []
    for _ in range(repeats):
        ours_times.append(_timed(ours, number))
        bare_times.append(_timed(bare, number))
    # sanity: the receiver saw a clean stream
    checker = receiver.checkers.get(name)
    assert checker is None or checker.counters.error == 0
    return min(ours_times), min(bare_times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer iterations (smoke run)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "bench_codec.txt")
    args = parser.parse_args(argv)
    number, repeats = (300, 3) if args.quick else (3000, 7)

    protocol = Protocol()
    codec = Codec(protocol)
    loads = robot_load(protocol, cycle=CYCLE)
    per_cycle = {m.name: m.frames_per_cycle for m in loads}

    lines = [
        "bench_codec: robot-bus codec (ours: encode with E2E protect + receive with E2E check,",
        "to and from typed records) vs bare cantools (Message.encode + Message.decode, defaults)",
        f"python {platform.python_version()}, python-can {can.__version__}, "
        f"cantools {cantools.__version__}, {platform.machine()}, {time.strftime('%Y-%m-%d')}",
        f"{number} frames x best of {repeats} repeats, interleaved",
        "",
        f"{'message':<20}{'ours us':>9}{'bare us':>9}{'ratio':>7}{'frames/cycle':>14}",
    ]
    weighted_ours = weighted_bare = 0.0
    ratios = []
    for name in RECORDS:
        ours, bare = bench_message(codec, name, number, repeats)
        ratio = ours / bare
        ratios.append(ratio)
        n = per_cycle.get(name, 0.0)
        weighted_ours += n * ours
        weighted_bare += n * bare
        lines.append(f"{name:<20}{ours:>9.1f}{bare:>9.1f}{ratio:>7.2f}{n:>14.1f}")
    cycle_ratio = weighted_ours / weighted_bare
    lines += [
        "",
        f"ratio ours/bare: max {max(ratios):.2f}, median {statistics.median(ratios):.2f}; "
        f"one robot's 200 ms cycle mix: {weighted_ours:.0f} us vs {weighted_bare:.0f} us "
        f"= {cycle_ratio:.2f}  (target <= {TARGET_RATIO:.1f}: "
        f"{'met' if max(ratios) <= TARGET_RATIO else 'NOT met'})",
        "",
        f"bus load of one robot per {CYCLE * 1000:.0f} ms cycle, worst-case bit stuffing "
        f"({frame_bits(8)} bits per DLC-8 frame incl. interframe space; "
        f"{frame_bits(8, worst_case_stuffing=False)} without stuffing)",
        f"{'message':<20}{'id':>6}{'period ms':>11}{'frames/cycle':>14}{'bit/s':>10}",
    ]
    for m in loads:
        period = "event" if m.period is None else f"{m.period * 1000:.0f}"
        lines.append(f"{m.name:<20}{m.frame_id:>#6x}{period:>11}{m.frames_per_cycle:>14.1f}{m.bits_per_second:>10.0f}")
    cyclic = total_bits_per_second(loads)
    burst = total_bits_per_second(
        robot_load(
            protocol, cycle=CYCLE, events_per_cycle={"EMCY_RUNTIME": 1, "EMCY_LOCISS": 1, "EMCY_BASE": 1, "GOAL_Set": 2}
        )
    )
    frames = sum(m.frames_per_cycle for m in loads)
    lines.append(f"{'total cyclic':<20}{'':>6}{'':>11}{frames:>14.1f}{cyclic:>10.0f}")
    for label, bps in (("cyclic", cyclic), ("cyclic + event burst", burst)):
        shares = ", ".join(f"{bps / rate * 100:.2f} % of {rate // 1000} kbit/s" for rate in BUS_RATES)
        lines.append(f"{label}: {bps:.0f} bit/s = {shares}")
    lines.append(
        f"target <= {TARGET_LOAD_500K * 100:.0f} % of 500 kbit/s: "
        f"{'met' if burst / 500_000 <= TARGET_LOAD_500K else 'NOT met'}"
    )

    text = "\n".join(lines) + "\n"
    print(text, end="")
    if not args.quick:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
        print(f"written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
