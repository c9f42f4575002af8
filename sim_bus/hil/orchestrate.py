"""A whole run: the simulator, the robots' daemons on its buses, the summary."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..scenario import Scenario
from .configs import robot_configs
from .coordinator import HilSimulator
from .daemons import InProcessDaemons, ProcessDaemons
from .options import HilError, HilOptions
from .results import HilResult


def _override(configs: list, overrides: dict[str, Any] | None) -> list:
    import dataclasses

    return configs if not overrides else [dataclasses.replace(c, **overrides) for c in configs]


def run_hil(
    scenario: Scenario,
    *,
    controller: str = "layered",
    tables: str | Path | None = None,
    bus: str = "virtual",
    processes: bool = False,
    time_mode: str = "lockstep",
    telemetry: str = "off",
    seed: int = 0,
    log_dir: str | Path | None = None,
    workdir: str | Path | None = None,
    options: HilOptions | None = None,
    ready_timeout: float = 60.0,
    greedy: bool = True,
    config_overrides: dict[str, Any] | None = None,
    on_started: Callable[[HilSimulator, Any], None] | None = None,
) -> HilResult:
    """Run ``scenario`` end to end through the real stack: emulated devices, one CAN bus per
    robot, one daemon per robot (in this process, or ``processes=True``: one ``locirl run``
    process each, over the socketcand gateway or SocketCAN).

    ``telemetry`` is a spec string (:func:`locirl_hw.telemetry.parse_spec`); the simulator
    logs the ground truth, every daemon its own view, all under one recording id.  With
    ``save:PATH`` in-process daemons log into the simulator's file, processes write
    ``PATH.robot<id>.rrd`` files beside it.  ``on_started(sim, daemons)`` is called once the
    daemons are up (tests use it to inject faults).  ``config_overrides`` replaces fields
    of every robot's :class:`~locirl_hw.runtime.RobotConfig` (e.g. ``align_to_locis``).  The
    summary gets a ``controller`` entry and, under ``daemons``, each daemon's final counters
    (:data:`DAEMON_SUMMARY_KEYS`; from processes, their last ``stopped`` log records).
    """
    import tempfile

    from locirl_hw.telemetry import new_recording_id, open_telemetry, parse_spec

    if processes and bus == "virtual":
        raise ValueError("daemon processes cannot join in-process virtual buses: use bus='socketcand' (or 'socketcan')")
    import dataclasses

    base = options or HilOptions()
    opts = dataclasses.replace(
        base, bus=bus, time_mode=time_mode, seed=seed, log_dir=base.log_dir if log_dir is None else Path(log_dir)
    )
    spec = parse_spec(telemetry)
    if spec.kind == "save":  # the daemons' config files live elsewhere: no relative paths
        assert spec.target is not None  # a save spec names its file
        spec = parse_spec(f"save:{Path(spec.target).resolve()}")
    recording_id = new_recording_id()
    tel = open_telemetry(spec, recording_id=recording_id) if spec.enabled else None
    opts.telemetry = tel
    tmp = None
    try:
        with HilSimulator(scenario, opts) as sim:
            sim.metrics.controller = controller
            if processes:
                if workdir is None:
                    tmp = tempfile.TemporaryDirectory(prefix="locirl-hil-")
                    workdir = tmp.name
                configs = robot_configs(
                    scenario,
                    sim,
                    controller=controller,
                    tables=tables,
                    seed=seed,
                    telemetry=str(spec),
                    recording_id=recording_id,
                    log=str(Path(workdir) / "daemons.log"),
                    greedy=greedy,
                    freshness_dir=workdir,
                )
                configs = _override(configs, config_overrides)
                daemons: ProcessDaemons | InProcessDaemons = ProcessDaemons(configs, workdir)
            else:
                configs = robot_configs(
                    scenario,
                    sim,
                    controller=controller,
                    tables=tables,
                    seed=seed,
                    recording_id=recording_id,
                    log=None,
                    greedy=greedy,
                )
                configs = _override(configs, config_overrides)
                daemons = InProcessDaemons(configs, telemetry=tel)
            try:
                daemons.start()
                try:
                    sim.wait_ready(ready_timeout, alive=daemons.alive)
                except (RuntimeError, TimeoutError) as exc:
                    if isinstance(daemons, ProcessDaemons):
                        tails = "\n".join(
                            f"--- robot {c.robot_id}:\n{daemons.stderr(i)[-2000:]}"
                            for i, c in enumerate(daemons.configs)
                        )
                        raise HilError(f"{exc}; daemon output:\n{tails}") from exc
                    raise HilError(str(exc)) from exc
                sim.send_goals()
                if on_started is not None:
                    on_started(sim, daemons)
                result = sim.run()
                if isinstance(daemons, InProcessDaemons):
                    _add_overrides(result.summary, daemons.summaries())
                    result.summary["daemons"] = [
                        _daemon_entry(d.config.robot_id, s) for d, s in zip(daemons.daemons, daemons.summaries())
                    ]
                if isinstance(daemons, ProcessDaemons):
                    daemons.stop()  # their last records hold their counters
                    assert workdir is not None  # daemon processes have one (a temporary one by default)
                    finals = _final_records(Path(workdir) / "daemons.log")
                    _add_overrides(result.summary, finals)
                    result.summary["daemons"] = [_daemon_entry(r.get("robot"), r) for r in finals]
                return result
            finally:
                daemons.stop()  # while their buses are still there
    finally:
        if tel is not None:
            tel.close()
        if tmp is not None:
            tmp.cleanup()


#: a daemon's counters in a HIL run's summary: decisions, timing and odometry, and what an
#: operator needs to see of its faults (E2E results, lifecycle entries and recoveries, the
#: watchdog conditions raised, SYNC plausibility, old LOCISS windows, refused commands)
DAEMON_SUMMARY_KEYS = (
    "state",
    "faults",
    "decisions",
    "stalled_decisions",
    "shielded_decisions",
    "sidestepped_decisions",
    "following_decisions",
    "timing",
    "odometry",
    "e2e",
    "lifecycle",
    "watchdog",
    "sync",
    "old_window_cycles",
    "commands_rejected",
    "command_rejection_stops",
    "state_cycles",
    "secoc",
)


def _daemon_entry(robot: object, counters: dict) -> dict:
    """One daemon's entry under a HIL summary's ``daemons``, from its summary (in-process) or its
    final ``stopped`` record (processes); a key the record lacks is left out."""
    return {"robot": robot, **{k: counters[k] for k in DAEMON_SUMMARY_KEYS if k in counters}}


def _add_overrides(summary: dict, daemons: list[dict]) -> None:
    """The run's override rate from the daemons' counters (as the direct runner counts it)."""
    received = sum(int(d.get("received_decisions", 0)) for d in daemons)
    overridden = sum(int(d.get("overridden_decisions", 0)) for d in daemons)
    summary["overrides"] = overridden / received if received else 0.0
    summary["received_decisions"] = received


def _final_records(log: Path) -> list[dict]:
    """Each daemon process's last ``stopped`` record in the shared log (its final counters)."""
    last: dict[object, dict] = {}
    try:
        lines = log.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return []
    for line in lines:
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict) and rec.get("event") == "stopped":
            last[rec.get("robot")] = rec
    return list(last.values())
