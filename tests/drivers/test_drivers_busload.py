"""Bus load of one robot (the issue's figure: <= 10 % of a 500 kbit/s bus) and the bit counts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from drivers.busload import frame_bits, robot_load, total_bits_per_second

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("dlc", range(9))
def test_worst_case_frame_bits_match_the_classic_formula(dlc: int):
    # Davis et al. 2007: C = (55 + 10 n) bit times for 11-bit identifiers
    assert frame_bits(dlc) == 55 + 10 * dlc
    assert frame_bits(dlc, worst_case_stuffing=False) == 47 + 8 * dlc


def test_one_robot_uses_well_under_10_percent_of_500_kbits(protocol):
    loads = robot_load(protocol, cycle=0.2)
    cyclic = total_bits_per_second(loads)
    burst = total_bits_per_second(
        robot_load(
            protocol,
            cycle=0.2,
            events_per_cycle={"EMCY_RUNTIME": 1, "EMCY_LOCISS": 1, "EMCY_BASE": 1, "GOAL_Set": 2, "GOAL_Clear": 2},
        )
    )
    assert cyclic / 500_000 <= 0.10 and burst / 500_000 <= 0.10
    per_cycle = {m.name: m.frames_per_cycle for m in loads}
    assert per_cycle["LOCISS_ReportA"] == per_cycle["LOCISS_ReportB"] == 1.0  # once per cycle
    assert per_cycle["BASE_Encoders"] >= 4.0  # >= 20 Hz


def test_bench_runs_quick():
    out = subprocess.run(
        [sys.executable, str(REPO / "tools" / "bench_codec.py"), "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert out.returncode == 0, out.stderr
    assert "target <= 10 % of 500 kbit/s: met" in out.stdout
    assert "ratio ours/bare" in out.stdout


def test_secoc_adds_one_authenticator_per_secured_frame(protocol):
    from drivers.secoc import SECURED, auth_name

    plain = {m.name: m.frames_per_cycle for m in robot_load(protocol, cycle=0.2)}
    secured = robot_load(protocol, cycle=0.2, secoc=True)
    per_cycle = {m.name: m.frames_per_cycle for m in secured}
    assert all(plain[auth_name(n)] == 0.0 for n in SECURED)
    assert all(per_cycle[auth_name(n)] == per_cycle[n] > 0 for n in SECURED if protocol.spec(n).period is not None)
    assert sum(per_cycle.values()) > sum(plain.values())
    assert total_bits_per_second(secured) / 500_000 <= 0.10
