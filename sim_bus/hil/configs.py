"""The robots' runtime configs for a run, and the TOML file ``locirl run --config`` reads."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..scenario import Scenario
from .coordinator import HilSimulator


def robot_configs(
    scenario: Scenario,
    sim: HilSimulator,
    *,
    controller: str = "layered",
    tables: str | Path | None = None,
    seed: int = 0,
    telemetry: str = "off",
    recording_id: str | None = None,
    log: str | None = None,
    greedy: bool = True,
    freshness_dir: str | Path | None = None,
) -> list:
    """One :class:`locirl_hw.runtime.RobotConfig` per robot, on the simulator's buses.

    The odometry frame is the world frame (``start`` = the scenario start).  The
    goal is sent over CAN at start (:meth:`HilSimulator.send_goals`, goal id 1,
    which the heartbeats then echo); it is also in the config, so that a daemon
    run on its own drives there too.  Either way the standing robot takes the
    goal's direction as its motion direction (as the direct runner starts), so
    the first decision sees the same goal sector.  The
    devices do not need the runtime's SYNC in real time, so ``sync_producer`` is
    off.  With SecOC on (``HilOptions.secoc``) each config carries its bus's key and, given
    ``freshness_dir``, a freshness file there (processes: a restarted daemon goes on from it).
    """
    from locirl_hw import encoding as enc
    from locirl_hw.runtime import RobotConfig
    from locirl_hw.tables.format import table_layout

    # the simulator's operator chose the table file: each daemon expects its layout
    layout = enc.TABLE1 if tables is None or controller != "layered" else table_layout(tables)
    out = []
    for i, spec in enumerate(scenario.robots):
        key = sim.links[i].secoc_key if sim.links else None
        out.append(
            RobotConfig(
                robot_id=spec.id,
                bus=sim.daemon_bus(i),
                time_mode=sim.options.time_mode,
                controller=controller,
                tables=None if tables is None else str(Path(tables).resolve()),
                layout=layout,
                greedy=greedy,
                seed=seed,
                start=(float(spec.start[0]), float(spec.start[1])),
                heading=math.degrees(spec.heading),
                goal=(float(spec.goal[0]), float(spec.goal[1])),
                goal_tolerance=scenario.params.goal_tolerance,
                comm_range=scenario.params.comm_range,
                robot_radius=scenario.params.robot_radius,
                ir_loss=scenario.params.ir_loss,
                cycle=scenario.params.cycle,
                sync_producer=False,
                telemetry=telemetry,
                recording_id=recording_id,
                log=log,
                log_level="error" if log is None else "info",  # info: the final record carries the counters
                secoc_key=None if key is None else key.hex(),
                secoc_freshness_file=(
                    None
                    if key is None or freshness_dir is None
                    else str(Path(freshness_dir).resolve() / f"freshness_r{spec.id}.json")
                ),
            )
        )
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def config_toml(config) -> str:
    """The TOML file ``locirl run --config`` reads for ``config`` (a RobotConfig)."""
    d = config.as_dict()
    lines = []
    for key in (
        "robot_id",
        "bus",
        "time_mode",
        "controller",
        "tables",
        "layout",
        "greedy",
        "unstick_after",
        "shield",
        "sidestep",
        "wall_follow",
        "ranging",
        "common_heading",
        "seed",
        "start",
        "heading",
        "goal",
        "goal_tolerance",
        "comm_range",
        "robot_radius",
        "ir_loss",
        "cycle",
        "sync_producer",
        "sync_period",
        "align_to_locis",
        "telemetry",
        "recording_id",
        "log",
        "log_level",
        "summary_period",
    ):
        v = d.get(key)
        if key == "log" and v is None:
            v = ""
        if v is None:
            continue
        lines.append(f"{key} = {_toml_value(v)}")
    b = d["base"]
    lines.append("")
    lines.append("[base]")
    for key in (
        "wheels",
        "mount_angles",
        "wheel_distance",
        "wheel_radius",
        "ticks_per_rev",
        "hold_heading",
        "wheel_speed_limit",
        "command_period",
        "command_timeout",
    ):
        lines.append(f"{key} = {_toml_value(b[key])}")
    lines.append("")
    lines.append("[watchdog]")
    lines.append(f"locis_silent_cycles = {config.locis_silent_cycles}")
    lines.append(f"encoder_stale_s = {_toml_value(config.encoder_stale_s)}")
    lines.append(f"fault_recovery_cycles = {config.fault_recovery_cycles}")
    if config.secoc_key is not None:
        lines.append("")
        lines.append("[secoc]")
        lines.append(f"key = {_toml_value(config.secoc_key)}")
        if config.secoc_freshness_file is not None:
            lines.append(f"freshness_file = {_toml_value(config.secoc_freshness_file)}")
    return "\n".join(lines) + "\n"
