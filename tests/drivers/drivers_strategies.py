"""Hypothesis strategies for the robot-bus records, over the DBC's full signal ranges."""

from __future__ import annotations

import dataclasses
import math

from hypothesis import strategies as st

from drivers.messages import (
    BaseFault,
    BaseState,
    BaseStatus,
    Emergency,
    EncoderSample,
    GoalClear,
    GoalSet,
    GoalState,
    Heartbeat,
    LocissConfig,
    LocissReport,
    NmtState,
    NodeId,
    RuntimeFault,
    RuntimeState,
    RuntimeStatus,
    Sync,
    WheelCommand,
    WheelMode,
)
from locirl_hw.observation import NOTHING, ChannelReport, Reception


def grid(lo_raw: int, hi_raw: int, scale: float) -> st.SearchStrategy[float]:
    """Physical values on a signal's grid (raw integer times scale)."""
    return st.integers(lo_raw, hi_raw).map(lambda raw: raw * scale)


channel_reports = st.one_of(
    st.just(NOTHING),
    st.builds(
        ChannelReport,
        st.sampled_from([Reception.ROBOT, Reception.OBSTACLE]),
        st.integers(1, 63),
        st.integers(0, 7),
        st.integers(0, 3),
    ),
)

syncs = st.builds(Sync, st.integers(0, 2**32 - 1), grid(0, 65535, 0.001))
emergencies = st.builds(
    Emergency, st.sampled_from(list(NodeId)), st.integers(0, 0xFFFF), st.integers(0, 0xFF), st.integers(0, 0xFFFFFF)
)
locis_reports = st.builds(LocissReport, st.integers(0, 1), st.integers(0, 15), st.tuples(*[channel_reports] * 4))
locis_configs = st.builds(LocissConfig, st.integers(0, 63), st.integers(0, 7), st.integers(0, 3), st.booleans())
wheel_commands = st.builds(WheelCommand, st.tuples(*[grid(-2047, 2047, 0.01)] * 4), st.sampled_from(list(WheelMode)))
encoder_samples = st.builds(EncoderSample, st.tuples(*[st.integers(0, 4095)] * 4), st.integers(0, 15))
base_statuses = st.builds(
    BaseStatus,
    st.sampled_from(list(BaseState)),
    st.integers(0, 255).map(BaseFault),
    st.integers(0, 4),
    grid(0, 65535, 0.01),
    st.integers(-128, 127),
    st.integers(0, 255),
)
heartbeats = st.builds(
    Heartbeat,
    st.sampled_from(list(RuntimeState)),
    st.integers(0, 65535),
    st.one_of(st.none(), st.integers(0, 31)),
    st.integers(0, 7),
    st.integers(0, 3),
    st.sampled_from(list(GoalState)),
    st.integers(0, 15),
    st.sampled_from(list(NmtState)),
)
runtime_statuses = st.builds(
    RuntimeStatus,
    st.integers(0, 255).map(RuntimeFault),
    st.integers(0, 255),
    st.integers(0, 255),
    st.integers(0, 255),
    st.integers(0, 4095),
    st.integers(0, 255),
)
goal_sets = st.builds(GoalSet, st.integers(0, 15), grid(-8388607, 8388607, 0.001), grid(-8388607, 8388607, 0.001))
goal_clears = st.builds(GoalClear, st.integers(0, 15))

#: strategy per record kind, named after the DBC message(s) it fills
RECORDS = {
    "SYNC": syncs,
    "EMCY": emergencies,
    "LOCISS_Report": locis_reports,
    "LOCISS_Config": locis_configs,
    "BASE_WheelCmd": wheel_commands,
    "BASE_Encoders": encoder_samples,
    "BASE_Status": base_statuses,
    "HEARTBEAT_RUNTIME": heartbeats,
    "STATUS_RUNTIME": runtime_statuses,
    "GOAL_Set": goal_sets,
    "GOAL_Clear": goal_clears,
}
any_record = st.one_of(*RECORDS.values())


def records_close(a: object, b: object) -> bool:
    """Field-wise equality, floats compared to well below the finest DBC resolution."""
    if type(a) is not type(b):
        return False
    if dataclasses.is_dataclass(a):
        return all(records_close(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))  # type: ignore[arg-type]
    if isinstance(a, tuple):
        return len(a) == len(b) and all(map(records_close, a, b))  # type: ignore[arg-type]
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(a, b, rel_tol=0, abs_tol=1e-6)  # type: ignore[arg-type]
    return a == b
