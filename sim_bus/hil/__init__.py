"""Hardware in the loop: the world model, the device emulators, one CAN bus per robot, two time modes.

:class:`HilSimulator` is the simulator side of a hardware-in-the-loop run.  For
every robot of a scenario it opens one CAN bus, puts the robot's emulated
LOCISS board and base on it (:mod:`sim_bus.emulators`), and acts as the
operator node (it sends each robot its goal, ``GOAL_Set``) and, in lock-step,
as the SYNC producer.  The robots' runtimes (``locirl_hw.runtime`` daemons,
in this process or one ``locirl run`` process each) are ordinary CAN nodes on
those buses; the simulator never calls into them.

Buses (``bus=``)
----------------
* ``virtual``: python-can's in-process ``virtual`` interface, one channel per
  robot (``locirl-<pid>-<n>-r<id>``); only daemons in this process can join.
* ``socketcand``: the same virtual channels, served to other processes by a
  :class:`~sim_bus.socketcand_gateway.SocketcandGateway` on 127.0.0.1; a
  daemon's bus string is ``socketcand:127.0.0.1:PORT/CHANNEL;tcp_tune=true``.
* ``socketcan``: Linux SocketCAN, ``vcan0``, ``vcan1``, ... (one per robot,
  ``socketcan_channels`` to choose others).

Whatever the bus, the simulator reads each robot's bus through one
connection (a reader thread per bus feeds that bus's bounded queue; the
coordinator works single-threaded, takes the queues in turn and each in arrival
order, so that a flood on one bus costs the others nothing but its bounded share;
frames a full queue cannot take are counted as ``rx_overruns``), and a second,
silent connection per bus sees every frame for the candump log
(:attr:`HilOptions.log_dir`).

Time modes
----------
*Lock-step* (``time_mode="lockstep"``), the protocol agreed with the runtime:
for step k the simulator first sends the device frames of step k (the encoder
samples and base status of the cycle that just ended, then the LOCISS window
sensed now), then ``SYNC(step=k, StepPeriod=cycle)``.  The daemon, on SYNC(k),
sets its clock to ``k * cycle``, handles everything received so far, runs one
cycle and sends the LOCISS config, the wheel command and its heartbeat.  Every
frame the simulator receives is handed to the devices at device time
``k * cycle``.  The simulator advances - integrates the world over one cycle,
50 ms base ticks, with the commanded wheel speeds - when every robot has
answered SYNC(k): its heartbeat and, if that heartbeat says ACTIVE or
SAFE_STOP, its wheel command and LOCISS config.  A robot that does not answer
within ``step_timeout`` (wall seconds; ``absent_timeout`` once it has missed
two steps in a row) is left behind: its base keeps the last command and its
500 ms watchdog, counted in device (simulated) time, stops it.  Nothing
depends on wall time, so a run is deterministic for a seed, and it runs as
fast as the daemons answer.

*Real time* (``time_mode="realtime"``): wall clock.  The simulator ticks every
50 ms on absolute deadlines: base dynamics and watchdogs, an encoder frame per
robot every tick, base status every second tick, and every fourth tick (one
cycle) the world integrates the cycle and each LOCISS board sends its window.
Frames are handed to the devices as they arrive (device time = wall seconds
since the start).  The daemons run on their own 200 ms timers; no SYNC.  The LOCISS boards
report on clocks of their own, as unsynchronised hardware does: the world is
sensed at every cycle boundary and robot i's board sends that window in tick
(i mod 4) of the cycle (``spread_locis``; the runtime aligns its timer to its
board's windows, ``RobotConfig.align_to_locis``).  For
the run the interpreter's thread switch interval is set to at most ``switch_interval``
(5 ms, Python's default): a shorter one lets the simulator loop interrupt a daemon in the
middle of its cycle more often (``tools/bench_switch_interval.py`` measures the
frame-to-command latency at several intervals).

Both modes: the world clock (``world.time``, the metrics, the recording)
starts at the first step in which some daemon's heartbeat says ACTIVE; the
steps before are the power-on phase (daemons configuring and filling their E2E
windows), in which nothing can move.  The run then lasts at most
``ceil(duration / cycle)`` world cycles and ends early when every robot has
reached its goal - as :func:`sim_bus.runner.run_direct`, whose
:class:`~sim_bus.metrics.RunMetrics` and :class:`~sim_bus.runner.Recording` it
reuses, so both runners' summaries mean the same.

``ideal_drive=True`` (with ``BaseModel(max_wheel_accel=None,
snap_to_behaviours=True)``, no slip and no noise: :func:`ideal_options`) moves a
robot whose wheels run at a behaviour's velocity by exactly that behaviour
through :meth:`~sim_bus.world.World.step`, the direct runner's code, and the
base counts exactly that motion on its encoders: the configuration in which a
lock-step run must equal the direct run.  It does so as long as the daemons'
dead reckoning (encoder ticks of 0.05 mm) does not tip a decision the true pose
would not (a goal bearing within a hair of a sector boundary).

The package by idea: :mod:`.options` (how a run is set up), :mod:`.results` (what it
returns), :mod:`.links` (one robot's bus), :mod:`.coordinator` (:class:`HilSimulator`) with
its two time modes :mod:`.lockstep` and :mod:`.realtime`, :mod:`.configs` (the robots'
runtime configs), :mod:`.daemons` (the two daemon launchers), :mod:`.orchestrate`
(:func:`run_hil`) and :mod:`.outputs` (:func:`write_outputs`).
"""

from __future__ import annotations

from .configs import config_toml, robot_configs
from .coordinator import HilSimulator
from .daemons import InProcessDaemons, ProcessDaemons
from .options import BUS_KINDS, TICK, TIME_MODES, HilError, HilOptions, ideal_options
from .orchestrate import run_hil
from .outputs import write_outputs
from .results import HilResult, TimingStats

__all__ = [
    "BUS_KINDS",
    "TICK",
    "TIME_MODES",
    "HilError",
    "HilOptions",
    "HilResult",
    "HilSimulator",
    "InProcessDaemons",
    "ProcessDaemons",
    "TimingStats",
    "config_toml",
    "ideal_options",
    "robot_configs",
    "run_hil",
    "write_outputs",
]
