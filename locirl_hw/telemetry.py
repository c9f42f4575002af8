"""Live telemetry: the simulator's ground truth and each daemon's view, in Rerun.

``rerun-sdk`` is imported only when telemetry is on: :func:`open_telemetry` with
``"off"`` returns a :class:`NullTelemetry` whose methods do nothing, and this
module imports no Rerun code at all, so a daemon started without telemetry
never loads it (the tests check ``sys.modules``).

Spec strings (the ``--telemetry`` option of the CLI and the daemon config)::

    off                  no telemetry (NullTelemetry)
    save:PATH            write an .rrd file (see "one run, one recording" below)
    connect:URL          stream to a running viewer or gRPC proxy,
                         e.g. connect:rerun+http://127.0.0.1:9876/proxy
    spawn                start a viewer on 127.0.0.1:9876 (or reuse the one
                         listening there) and stream to it

One run, one recording
----------------------
The simulator creates the recording id (:func:`new_recording_id`) and hands it
to every daemon of the run (config or command line); all of them open their
telemetry with that id and the same application id, so a viewer shows one
recording holding the world and every robot's view, on the shared ``sim``
timeline (seconds of simulated time) and, when given, the ``cycle`` sequence.

* ``connect:URL`` / ``spawn``: every process streams into the same viewer,
  which merges the streams live (same application and recording id).
* ``save:PATH``: every process writes its own file, because an .rrd file has one
  writer.  The process that opens telemetry without a ``name`` (the simulator)
  writes ``PATH`` itself; one opened with ``name="robot3"`` writes
  ``<stem>.robot3<suffix>`` beside it (:func:`per_process_path`), e.g.
  ``out/run.rrd`` and ``out/run.robot3.rrd``.  Opening the files together
  (``rerun out/*.rrd``) shows one recording, since they share the recording id.

Every stream (simulator or daemon) sends the layout of :func:`make_blueprint`
once, when it opens; the blueprint names no robot and has fixed view ids, so
all the streams of a run send the same one and the last to arrive changes
nothing.  In an .rrd file it is a blueprint store beside the recording.

Entity paths
------------
``world/...`` is simulator ground truth: ``world/walls``, ``world/obstacles``
(static), ``world/robots`` (discs with labels ``R<id>``), ``world/goals``,
``world/trails`` (one line strip per robot, extended once per ``trail_period``
of sim time), ``world/receptions/links`` (a line from each receiver to each robot it
receives), ``world/receptions/obstacles`` (short arrows along the channels that
see a reflection), ``world/collisions`` (markers), ``world/events`` (text log) and
``world/speeds`` (the true speed of every robot, m/s, one series each).

``robots/<id>/...`` is what the daemon of robot ``<id>`` believes:
``pose`` (the dead-reckoned position, Points2D, same frame as ``world``),
``odometry`` (scalars x, y, theta), ``behaviour`` (scalars: b_g, the eight
layer-2 behaviours s0..s7, the groups A, B, C, the final b; NaN where a layer
gave none), ``e2e`` (one scalar per end-to-end counter), ``timing``
(cycle_time_s, latency_s), ``rules``, ``ranging``, ``state`` (a text entry on
every state change and fault change), and for the state timeline ``lifecycle``
(the lifecycle state) and ``faults`` (the active watchdog faults, ``ok`` when
none).  Behaviour values use the one encoding of :mod:`locirl_hw.encoding`
(b = 4 d + s).  Two more roots hold one entity per robot, so that one view
shows every robot's: ``speeds/<id>/commanded`` and ``speeds/<id>/odometry``
(m/s) and ``counters/<id>`` (the daemon's E2E, watchdog and fault counters,
one series each).  :class:`RobotPaths` names them all.

Cost: one daemon cycle (:meth:`RerunTelemetry.log_daemon_cycle` and
:meth:`RerunTelemetry.log_daemon_status`) is about nine Rerun log calls
(each about 25-30 us of Python-side encoding), about 0.25-0.4 ms to a file;
per-entity constants (colours, labels, radii, series names) are logged once as
static data, since every extra component costs as much again.  NullTelemetry
costs one method call (< 0.1 us).
"""

from __future__ import annotations

import functools
import logging
import math
import os
import shutil
import socket
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable
from urllib.parse import urlsplit

import numpy as np

from . import encoding as enc

if TYPE_CHECKING:  # pragma: no cover - typing only, never imported at run time
    import rerun
    import rerun.blueprint

__all__ = [
    "Telemetry",
    "NullTelemetry",
    "RerunTelemetry",
    "TelemetrySpec",
    "parse_spec",
    "open_telemetry",
    "new_recording_id",
    "per_process_path",
    "spawn_viewer",
    "robot_color",
    "make_blueprint",
    "RobotPaths",
    "DEFAULT_VIEWER_PORT",
    "BEHAVIOUR_SERIES",
    "RULE_SERIES",
    "LIFECYCLE_COLORS",
]

_log = logging.getLogger(__name__)

SpecKind = Literal["off", "save", "connect", "spawn"]

#: where ``spawn`` starts (or finds) the viewer; Rerun's own default port
DEFAULT_VIEWER_PORT = 9876
_URL_SCHEMES = ("rerun", "rerun+http", "rerun+https")

#: the daemon's behaviour layers, in the order of the ``robots/<id>/behaviour`` series
BEHAVIOUR_SERIES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("goal", ("b_g",)),
    ("single", tuple(f"s{n}" for n in range(enc.N_DIRECTIONS))),
    ("groups", enc.GROUP_NAMES),
    ("final", ("b",)),
)
_BEHAVIOUR_NAMES = [name for _, names in BEHAVIOUR_SERIES for name in names]
#: the layered controller's deployment rules, per cycle 0/1 (``robots/<id>/rules``): the robot
#: was stalled and drew a move; the shield replaced the tables' choice (stop, a detour or a
#: sidestep); the shield's sidestep turned the move away from a parallel robot beside; the
#: robot was following an obstacle (controllers.wall_follow)
RULE_SERIES = ("stalled", "shielded", "sidestepped", "following")
#: the lifecycle states (drivers.messages.RuntimeState names) in the state timeline, RGBA
LIFECYCLE_COLORS: dict[str, int] = {
    "UNCONFIGURED": 0x9E9E9EFF,
    "INACTIVE": 0x90A4AEFF,
    "ACTIVE": 0x43A047FF,
    "SAFE_STOP": 0xFFA000FF,
    "FAULT": 0xE53935FF,
    "FINALIZED": 0x616161FF,
}
#: the faults lane when no watchdog fault is active
NO_FAULT = "ok"

# --- entity paths: the one place that names them ---------------------------------------------

#: the simulator's ground truth
WORLD = "world"
WORLD_WALLS = f"{WORLD}/walls"
WORLD_OBSTACLES = f"{WORLD}/obstacles"
WORLD_ROBOTS = f"{WORLD}/robots"
WORLD_GOALS = f"{WORLD}/goals"
WORLD_TRAILS = f"{WORLD}/trails"
WORLD_SPEEDS = f"{WORLD}/speeds"
WORLD_LINKS = f"{WORLD}/receptions/links"
WORLD_REFLECTIONS = f"{WORLD}/receptions/obstacles"
WORLD_COLLISIONS = f"{WORLD}/collisions"
WORLD_EVENTS = f"{WORLD}/events"
#: roots of the per-robot entities: ``robots/<id>/...`` is what the daemon believes; every
#: robot's speeds and counters have roots of their own, so that one view shows those of every
#: robot without knowing which robots there are (see :func:`make_blueprint`)
ROBOTS = "robots"
SPEEDS = "speeds"
COUNTERS = "counters"


@dataclass(frozen=True)
class RobotPaths:
    """The entity paths robot ``<id>``'s daemon logs into (:meth:`RobotPaths.of`)."""

    pose: str
    odometry: str
    behaviour: str
    e2e: str
    timing: str
    rules: str
    ranging: str
    #: text log: lifecycle transitions and fault changes
    state: str
    #: state timelines: the lifecycle state; the watchdog faults (``ok`` when none)
    lifecycle: str
    faults: str
    #: time series: the commanded and the dead-reckoned speed (m/s); the daemon's counters
    speed_commanded: str
    speed_odometry: str
    counters: str

    @staticmethod
    @functools.cache
    def of(robot_id: int) -> RobotPaths:
        rid = int(robot_id)
        own = f"{ROBOTS}/{rid}"
        return RobotPaths(
            pose=f"{own}/pose",
            odometry=f"{own}/odometry",
            behaviour=f"{own}/behaviour",
            e2e=f"{own}/e2e",
            timing=f"{own}/timing",
            rules=f"{own}/rules",
            ranging=f"{own}/ranging",
            state=f"{own}/state",
            lifecycle=f"{own}/lifecycle",
            faults=f"{own}/faults",
            speed_commanded=f"{SPEEDS}/{rid}/commanded",
            speed_odometry=f"{SPEEDS}/{rid}/odometry",
            counters=f"{COUNTERS}/{rid}",
        )


# --- the operator's layout -------------------------------------------------------------------

#: the views of :func:`make_blueprint`, by name
VIEW_MAP = "Map"
VIEW_LIFECYCLE = "Lifecycle and faults"
VIEW_SPEEDS = "Speeds"
VIEW_COUNTERS = "Counters"
VIEW_EVENTS = "Events"


def make_blueprint() -> rerun.blueprint.Blueprint:
    """The viewer layout every telemetry stream sends once, when it opens.

    The map (ground truth, the daemons' poses and ranging estimates) beside a state timeline
    of every robot's lifecycle and faults, every robot's speeds, its counters and the event
    log.  It names no robot (each view takes a whole subtree) and its views and containers
    have fixed ids, so the simulator and every daemon of a run send the same blueprint: in a
    viewer the streams of one run share, whichever arrives last changes nothing.
    """
    import rerun.blueprint as rrb

    def fixed(part: Any, key: str) -> Any:
        part.id = uuid.uuid5(uuid.NAMESPACE_URL, f"locirl_hw.telemetry/{key}")
        return part

    views = {
        VIEW_MAP: rrb.Spatial2DView(
            name=VIEW_MAP, origin="/", contents=[f"+ /{WORLD}/**", f"+ /{ROBOTS}/**", f"- /{WORLD_SPEEDS}"]
        ),
        VIEW_LIFECYCLE: rrb.StateTimelineView(name=VIEW_LIFECYCLE, origin=f"/{ROBOTS}"),
        VIEW_SPEEDS: rrb.TimeSeriesView(
            name=VIEW_SPEEDS, origin="/", contents=[f"+ /{SPEEDS}/**", f"+ /{WORLD_SPEEDS}"]
        ),
        VIEW_COUNTERS: rrb.TimeSeriesView(name=VIEW_COUNTERS, origin=f"/{COUNTERS}"),
        VIEW_EVENTS: rrb.TextLogView(name=VIEW_EVENTS, origin="/", contents=[f"+ /{WORLD_EVENTS}", f"+ /{ROBOTS}/**"]),
    }
    for name, view in views.items():
        fixed(view, f"view/{name}")
    side = fixed(
        rrb.Vertical(
            views[VIEW_LIFECYCLE],
            views[VIEW_SPEEDS],
            fixed(rrb.Tabs(views[VIEW_COUNTERS], views[VIEW_EVENTS]), "tabs"),
        ),
        "side",
    )
    root = fixed(rrb.Horizontal(views[VIEW_MAP], side, column_shares=[3, 2]), "root")
    return rrb.Blueprint(root, rrb.TimePanel(timeline="sim"))


Point = Sequence[float]


# --- spec ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TelemetrySpec:
    """A parsed telemetry spec: ``kind`` and, for save/connect, the path or URL."""

    kind: SpecKind
    target: str | None = None

    @property
    def enabled(self) -> bool:
        return self.kind != "off"

    def __str__(self) -> str:
        return self.kind if self.target is None else f"{self.kind}:{self.target}"


def parse_spec(spec: str | TelemetrySpec) -> TelemetrySpec:
    """Parse ``off | save:PATH | connect:URL | spawn``.

    :raises ValueError: on anything else, naming the accepted forms.
    """
    if isinstance(spec, TelemetrySpec):
        return spec
    if not isinstance(spec, str):
        raise TypeError(f"telemetry spec must be a string, got {type(spec).__name__}")
    s = spec.strip()
    forms = "expected off, save:PATH, connect:URL or spawn"
    if s in ("off", "spawn"):
        return TelemetrySpec(s)  # type: ignore[arg-type]  # ``in`` does not narrow str to SpecKind
    kind, sep, target = s.partition(":")
    target = target.strip()
    if sep and kind == "save":
        if not target:
            raise ValueError(f"telemetry spec {spec!r}: save needs a path (save:PATH)")
        return TelemetrySpec("save", target)
    if sep and kind == "connect":
        url = urlsplit(target)
        try:
            port_ok = url.port is None or 0 < url.port < 65536
        except ValueError:
            port_ok = False
        if url.scheme not in _URL_SCHEMES or not url.hostname or not port_ok:
            raise ValueError(
                f"telemetry spec {spec!r}: connect needs a Rerun URL such as "
                f"rerun+http://127.0.0.1:{DEFAULT_VIEWER_PORT}/proxy"
            )
        return TelemetrySpec("connect", target)
    raise ValueError(f"telemetry spec {spec!r}: {forms}")


def new_recording_id() -> str:
    """A fresh recording id for one run (the simulator makes it, the daemons reuse it)."""
    return str(uuid.uuid4())


def per_process_path(path: str | os.PathLike[str], name: str | None) -> Path:
    """The .rrd file one process writes for ``save:PATH``: PATH itself, or ``<stem>.<name><suffix>``."""
    p = Path(path)
    if not name:
        return p
    if any(c in name for c in "/\\") or name in (".", ".."):
        raise ValueError(f"telemetry name {name!r} must not contain path separators")
    return p.with_name(f"{p.stem}.{name}{p.suffix or '.rrd'}")


# --- interface ---------------------------------------------------------------------------


@runtime_checkable
class Telemetry(Protocol):
    """What the simulator and the daemons log; :class:`NullTelemetry` does nothing.

    Times ``t`` are seconds of simulated time (the ``sim`` timeline); ``cycle``,
    when given, is the control cycle number (the ``cycle`` timeline).  Positions
    are metres in the world frame.  ``enabled`` lets callers skip building
    arguments when telemetry is off.
    """

    enabled: bool

    def log_world_static(self, walls: Sequence[Any], obstacles: Sequence[Any]) -> None:
        """Walls (``((x0, y0), (x1, y1))`` or objects with ``.start``/``.end``) and disc
        obstacles (``((x, y), r)`` or objects with ``.center``/``.radius``), once."""

    def log_robots(
        self, t: float, ids: Sequence[int], positions: Any, radius: float, goals: Any, *, cycle: int | None = None
    ) -> None:
        """Ground-truth positions ``(R, 2)`` and goals ``(R, 2)`` of robots ``ids``."""

    def log_receptions(
        self,
        t: float,
        ids: Sequence[int],
        positions: Any,
        sender_ids: Any,
        *,
        headings: Any = None,
        cycle: int | None = None,
    ) -> None:
        """What each robot's physical channel k received: ``sender_ids (R, 8)``, 0 for
        nothing, the robot's own id for a reflection; ``headings (R,)`` in radians (default 0)."""

    def log_collision(
        self, t: float, ids_involved: Sequence[int], position: Point, *, cycle: int | None = None
    ) -> None:
        """A contact event of two robots (two ids) or of one robot with a wall/obstacle (one id)."""

    def log_daemon_cycle(
        self,
        t: float,
        robot_id: int,
        pose: Sequence[float],
        state: str,
        behaviours: Mapping[str, Any],
        e2e: Mapping[str, int],
        cycle_time_s: float,
        latency_s: float,
        *,
        cycle: int | None = None,
        neighbours: Sequence[tuple[int, float, float, float]] | None = None,
    ) -> None:
        """One daemon cycle: dead-reckoned ``pose (x, y, theta)``, lifecycle ``state``,
        ``behaviours`` per layer (``goal``: b, ``single``: 8, ``groups``: 3, ``final``: b;
        missing layers or None entries are NaN; optional ``stalled`` / ``shielded`` / ``sidestepped`` /
        ``following`` flags go to ``robots/<id>/rules``), E2E counters, timing; ``neighbours``: where
        the ranging puts the robots around, (ID, x, y, range spread m) in the odometry frame
        (``robots/<id>/ranging``, a disc per robot as wide as the spread)."""

    def log_daemon_status(
        self,
        t: float,
        robot_id: int,
        *,
        faults: Iterable[str] = (),
        speed: float | None = None,
        counters: Mapping[str, float] | None = None,
        cycle: int | None = None,
    ) -> None:
        """What an operator watches of one daemon cycle: the active watchdog ``faults`` (their
        names), the commanded ``speed`` (m/s) and the daemon's ``counters`` (E2E, watchdog and
        fault counts since start, one series each)."""

    def close(self) -> None:
        """Flush and release the sink (idempotent)."""

    def __enter__(self) -> Telemetry: ...

    def __exit__(self, *exc: object) -> None: ...


class NullTelemetry:
    """Telemetry off: every method returns at once."""

    enabled = False

    def log_world_static(self, walls: Sequence[Any], obstacles: Sequence[Any]) -> None:
        pass

    def log_robots(
        self, t: float, ids: Sequence[int], positions: Any, radius: float, goals: Any, *, cycle: int | None = None
    ) -> None:
        pass

    def log_receptions(
        self,
        t: float,
        ids: Sequence[int],
        positions: Any,
        sender_ids: Any,
        *,
        headings: Any = None,
        cycle: int | None = None,
    ) -> None:
        pass

    def log_collision(
        self, t: float, ids_involved: Sequence[int], position: Point, *, cycle: int | None = None
    ) -> None:
        pass

    def log_daemon_cycle(
        self,
        t: float,
        robot_id: int,
        pose: Sequence[float],
        state: str,
        behaviours: Mapping[str, Any],
        e2e: Mapping[str, int],
        cycle_time_s: float,
        latency_s: float,
        *,
        cycle: int | None = None,
        neighbours: Sequence[tuple[int, float, float, float]] | None = None,
    ) -> None:
        pass

    def log_daemon_status(
        self,
        t: float,
        robot_id: int,
        *,
        faults: Iterable[str] = (),
        speed: float | None = None,
        counters: Mapping[str, float] | None = None,
        cycle: int | None = None,
    ) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> NullTelemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- the Rerun implementation ----------------------------------------------------------------

# tab10, so that a robot has the same colour in the world view and in its own view
_PALETTE = np.array(
    [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ],
    dtype=np.uint8,
)
_GREY = (120, 120, 120)
_RED = (230, 30, 30)
_LINK = (90, 160, 255)


def robot_color(robot_id: int) -> tuple[int, int, int]:
    """The colour of robot ``robot_id`` in every view."""
    r, g, b = _PALETTE[(int(robot_id) - 1) % len(_PALETTE)]
    return int(r), int(g), int(b)


def _wall_points(w: Any) -> tuple[Point, Point]:
    if hasattr(w, "start"):
        return w.start, w.end
    a, b = w
    return a, b


def _obstacle_disc(o: Any) -> tuple[Point, float]:
    if hasattr(o, "center"):
        return o.center, float(o.radius)
    c, r = o
    return c, float(r)


def _nan_list(values: Any, n: int) -> list[float]:
    """``n`` floats from a scalar, a sequence or None (None entries become NaN)."""
    if values is None:
        return [math.nan] * n
    if np.ndim(values) == 0:
        values = [values]
    out = [math.nan if v is None else float(v) for v in values]
    if len(out) != n:
        raise ValueError(f"expected {n} values, got {len(out)}")
    return out


class RerunTelemetry:
    """Telemetry into one :class:`rerun.RecordingStream` of its own (never the global one),
    so that several of them (simulator and in-process daemons) coexist in one process.

    Build it with :func:`open_telemetry`.  Methods may be called from any thread.
    """

    enabled = True

    def __init__(
        self,
        spec: TelemetrySpec,
        *,
        app_id: str = "locirl",
        recording_id: str | uuid.UUID | None = None,
        name: str | None = None,
        trail_period: float = 1.0,
        flush_timeout: float = 5.0,
        viewer_port: int = DEFAULT_VIEWER_PORT,
    ) -> None:
        import rerun as rr  # the only place Rerun is imported

        if not spec.enabled:
            raise ValueError("RerunTelemetry needs an enabled spec; use NullTelemetry for off")
        self._rr = rr
        self.spec = spec
        self.name = name
        self.recording_id = str(recording_id) if recording_id is not None else new_recording_id()
        self.path: Path | None = None
        self.trail_period = trail_period
        self.flush_timeout = flush_timeout
        self._lock = threading.Lock()
        self._closed = False
        url = spec.target
        if spec.kind == "save":
            assert spec.target is not None
            self.path = per_process_path(spec.target, name)
            self.path.parent.mkdir(parents=True, exist_ok=True)
        elif spec.kind == "connect":
            assert url is not None
            _check_reachable(url)
        else:  # spawn
            spawn_viewer(viewer_port)
            url = f"rerun+http://127.0.0.1:{viewer_port}/proxy"
        rec = rr.RecordingStream(app_id, recording_id=self.recording_id, make_default=False, make_thread_default=False)
        rec.set_log_tick_enabled(False)  # keep log_time (wall clock), drop the per-call tick
        if self.path is not None:
            rec.save(self.path)
        else:
            rec.connect_grpc(url)
        self._rec: rerun.RecordingStream = rec
        #: the layout went out (once, first thing on the sink; see :func:`make_blueprint`)
        self.blueprint_sent = False
        try:
            rec.send_blueprint(make_blueprint(), make_active=True, make_default=True)
            self.blueprint_sent = True
        except Exception as exc:  # noqa: BLE001 - without a layout the viewer makes its own; the data still flow
            _log.warning("telemetry %s: blueprint not sent (%s: %s)", spec, type(exc).__name__, exc)
        # caches of what was logged once (static) or last
        self._static_done: set[str] = set()
        self._robot_ids: tuple[int, ...] | None = None
        self._goals: np.ndarray | None = None
        self._trails: list[list[tuple[float, float]]] = []
        self._next_trail_t = -math.inf
        self._collisions: list[tuple[float, float]] = []
        self._states: dict[int, str] = {}
        self._e2e_keys: dict[int, tuple[str, ...]] = {}
        self._world_last: tuple[float, np.ndarray] | None = None  # (t, positions) for the true speeds
        self._odometry_last: dict[int, tuple[float, float, float]] = {}  # robot -> (t, x, y)
        self._faults: dict[int, tuple[str, ...]] = {}
        self._counter_keys: dict[int, list[str]] = {}

    # --- helpers ---------------------------------------------------------------------

    def _time(self, t: float, cycle: int | None) -> None:
        rec = self._rec
        rec.reset_time()  # no stale 'cycle' from a previous call of this thread
        rec.set_time("sim", duration=float(t))
        if cycle is not None:
            rec.set_time("cycle", sequence=int(cycle))

    def _static_once(self, path: str, make: Callable[[], Any]) -> None:
        """Log ``make()`` as static data of ``path`` the first time only."""
        if path not in self._static_done:
            self._static_done.add(path)
            self._rec.log(path, make(), static=True)

    # --- simulator ground truth --------------------------------------------------------

    def log_world_static(self, walls: Sequence[Any], obstacles: Sequence[Any]) -> None:
        rr = self._rr
        with self._lock:
            if self._closed:
                return
            strips = [[list(map(float, a)), list(map(float, b))] for a, b in map(_wall_points, walls)]
            self._rec.log(WORLD_WALLS, rr.LineStrips2D(strips, radii=0.02, colors=_GREY), static=True)
            discs = [_obstacle_disc(o) for o in obstacles]
            centers = np.array([c for c, _ in discs], dtype=np.float64).reshape(-1, 2)
            radii = np.array([r for _, r in discs], dtype=np.float32)
            self._rec.log(WORLD_OBSTACLES, rr.Points2D(centers, radii=radii, colors=_GREY), static=True)

    def log_robots(
        self, t: float, ids: Sequence[int], positions: Any, radius: float, goals: Any, *, cycle: int | None = None
    ) -> None:
        rr = self._rr
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        goal = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        id_t = tuple(int(i) for i in ids)
        with self._lock:
            if self._closed:
                return
            self._time(t, cycle)
            rec = self._rec
            if id_t != self._robot_ids:  # constants: once per set of robots
                self._robot_ids = id_t
                colors = np.array([robot_color(i) for i in id_t], dtype=np.uint8).reshape(-1, 3)
                rec.log(
                    WORLD_ROBOTS,
                    rr.Points2D.from_fields(
                        radii=float(radius), colors=colors, labels=[f"R{i}" for i in id_t], show_labels=True
                    ),
                    static=True,
                )
                rec.log(
                    WORLD_GOALS,
                    rr.Points2D.from_fields(radii=0.05, colors=colors, labels=[f"G{i}" for i in id_t]),
                    static=True,
                )
                rec.log(WORLD_TRAILS, rr.LineStrips2D.from_fields(radii=0.01, colors=colors), static=True)
                rec.log(WORLD_SPEEDS, rr.SeriesLines(names=[f"R{i} true" for i in id_t], colors=colors), static=True)
                self._trails = [[] for _ in id_t]
                self._goals = None
                self._next_trail_t = -math.inf
                self._world_last = None
            rec.log(WORLD_ROBOTS, rr.Points2D(pos))
            last = self._world_last
            if last is not None and t > last[0]:
                rec.log(WORLD_SPEEDS, rr.Scalars(np.hypot(*(pos - last[1]).T) / (t - last[0])))
            if last is None or t != last[0]:
                self._world_last = (t, pos.copy())
            if self._goals is None or not np.array_equal(self._goals, goal):
                self._goals = goal.copy()
                rec.log(WORLD_GOALS, rr.Points2D(goal))
            if t >= self._next_trail_t:
                self._next_trail_t = t + self.trail_period
                for trail, p in zip(self._trails, pos):
                    trail.append((float(p[0]), float(p[1])))
                rec.log(WORLD_TRAILS, rr.LineStrips2D(self._trails))

    def log_receptions(
        self,
        t: float,
        ids: Sequence[int],
        positions: Any,
        sender_ids: Any,
        *,
        headings: Any = None,
        cycle: int | None = None,
    ) -> None:
        rr = self._rr
        idv = np.asarray(ids, dtype=np.int64).reshape(-1)
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        snd = np.asarray(sender_ids, dtype=np.int64).reshape(len(idv), -1)
        head = (
            np.zeros(len(idv))
            if headings is None
            else np.broadcast_to(np.asarray(headings, dtype=np.float64), (len(idv),))
        )
        own = snd == idv[:, None]
        # receiver -> sender lines
        ri, _ = np.nonzero((snd > 0) & ~own)
        senders = snd[(snd > 0) & ~own]
        order = np.argsort(idv)
        slot = np.searchsorted(idv[order], senders)
        slot = np.minimum(slot, len(idv) - 1)
        known = idv[order][slot] == senders  # a sender outside ``ids`` is not drawn
        ri, sj = ri[known], order[slot[known]]
        links = np.stack([pos[ri], pos[sj]], axis=1)
        # reflections: a short arrow along the channel's direction
        oi, ok = np.nonzero(own & (snd > 0))
        angle = head[oi] + ok * enc.SECTOR
        vectors = 0.35 * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        with self._lock:
            if self._closed:
                return
            self._time(t, cycle)
            self._static_once(WORLD_LINKS, lambda: rr.LineStrips2D.from_fields(colors=_LINK, radii=0.008))
            self._rec.log(WORLD_LINKS, rr.LineStrips2D(links))
            self._static_once(WORLD_REFLECTIONS, lambda: rr.Arrows2D.from_fields(colors=_RED, radii=0.01))
            self._rec.log(WORLD_REFLECTIONS, rr.Arrows2D(origins=pos[oi], vectors=vectors))

    def log_collision(
        self, t: float, ids_involved: Sequence[int], position: Point, *, cycle: int | None = None
    ) -> None:
        rr = self._rr
        x, y = float(position[0]), float(position[1])
        who = [int(i) for i in ids_involved]
        if len(who) == 1:
            text = f"collision: R{who[0]} hit a wall/obstacle at ({x:.2f}, {y:.2f})"
        else:
            text = f"collision: {'-'.join(f'R{i}' for i in who)} at ({x:.2f}, {y:.2f})"
        with self._lock:
            if self._closed:
                return
            self._time(t, cycle)
            self._collisions.append((x, y))
            self._rec.log(WORLD_EVENTS, rr.TextLog(text, level=rr.TextLogLevel.WARN))
            self._static_once(WORLD_COLLISIONS, lambda: rr.Points2D.from_fields(radii=0.06, colors=_RED))
            self._rec.log(WORLD_COLLISIONS, rr.Points2D(self._collisions))

    # --- the daemon's view ------------------------------------------------------------

    def log_daemon_cycle(
        self,
        t: float,
        robot_id: int,
        pose: Sequence[float],
        state: str,
        behaviours: Mapping[str, Any],
        e2e: Mapping[str, int],
        cycle_time_s: float,
        latency_s: float,
        *,
        cycle: int | None = None,
        neighbours: Sequence[tuple[int, float, float, float]] | None = None,
    ) -> None:
        rr = self._rr
        rid = int(robot_id)
        paths = RobotPaths.of(rid)
        x, y, theta = (float(v) for v in pose)
        values: list[float] = []
        for layer, names in BEHAVIOUR_SERIES:
            values += _nan_list(behaviours.get(layer), len(names))
        with self._lock:
            if self._closed:
                return
            self._time(t, cycle)
            rec = self._rec
            if paths.pose not in self._static_done:
                self._static_done.add(paths.pose)
                rec.log(
                    paths.pose,
                    rr.Points2D.from_fields(radii=0.05, colors=robot_color(rid), labels=f"R{rid} odom"),
                    static=True,
                )
                rec.log(paths.odometry, rr.SeriesLines(names=["x", "y", "theta"]), static=True)
                rec.log(paths.behaviour, rr.SeriesLines(names=_BEHAVIOUR_NAMES), static=True)
                rec.log(paths.timing, rr.SeriesLines(names=["cycle_time_s", "latency_s"]), static=True)
                rec.log(paths.speed_odometry, rr.SeriesLines(names=f"R{rid} odometry"), static=True)
                rec.log(
                    paths.lifecycle,
                    rr.StateConfiguration(values=list(LIFECYCLE_COLORS), colors=list(LIFECYCLE_COLORS.values())),
                    static=True,
                )
            rec.log(paths.pose, rr.Points2D([[x, y]]))
            rec.log(paths.odometry, rr.Scalars([x, y, theta]))
            rec.log(paths.behaviour, rr.Scalars(values))
            last = self._odometry_last.get(rid)
            if last is not None and t > last[0]:
                rec.log(paths.speed_odometry, rr.Scalars(math.hypot(x - last[1], y - last[2]) / (t - last[0])))
            if last is None or t != last[0]:
                self._odometry_last[rid] = (t, x, y)
            if e2e:
                keys = self._e2e_keys.get(rid)
                if keys is None or set(keys) != e2e.keys():
                    keys = tuple(sorted(e2e))
                    self._e2e_keys[rid] = keys
                    rec.log(paths.e2e, rr.SeriesLines(names=list(keys)), static=True)
                rec.log(paths.e2e, rr.Scalars([float(e2e[k]) for k in keys]))
            rec.log(paths.timing, rr.Scalars([float(cycle_time_s), float(latency_s)]))
            rules = [behaviours.get(k) for k in RULE_SERIES]
            if any(v is not None for v in rules):
                if paths.rules not in self._static_done:
                    self._static_done.add(paths.rules)
                    rec.log(paths.rules, rr.SeriesLines(names=list(RULE_SERIES)), static=True)
                rec.log(paths.rules, rr.Scalars([math.nan if v is None else float(v) for v in rules]))
            if neighbours is not None:
                # cleared when nothing is tracked, so a stale estimate never lingers on screen
                rec.log(
                    paths.ranging,
                    rr.Points2D(
                        [[n[1], n[2]] for n in neighbours],
                        radii=[max(0.02, n[3] / 2) for n in neighbours],
                        colors=[robot_color(rid)] * len(neighbours),
                        labels=[f"R{rid} sees R{n[0]}" for n in neighbours],
                    ),
                )
            if self._states.get(rid) != state:
                before = self._states.get(rid)
                self._states[rid] = state
                text = state if before is None else f"{before} -> {state}"
                rec.log(paths.state, rr.TextLog(text, level=rr.TextLogLevel.INFO))
                rec.log(paths.lifecycle, rr.StateChange(state=state))

    def log_daemon_status(
        self,
        t: float,
        robot_id: int,
        *,
        faults: Iterable[str] = (),
        speed: float | None = None,
        counters: Mapping[str, float] | None = None,
        cycle: int | None = None,
    ) -> None:
        rr = self._rr
        rid = int(robot_id)
        paths = RobotPaths.of(rid)
        active = tuple(sorted(str(f) for f in faults))
        with self._lock:
            if self._closed:
                return
            self._time(t, cycle)
            rec = self._rec
            if paths.faults not in self._static_done:
                self._static_done.add(paths.faults)
                rec.log(
                    paths.faults,
                    rr.StateConfiguration(values=[NO_FAULT], colors=[LIFECYCLE_COLORS["ACTIVE"]]),
                    static=True,
                )
                rec.log(paths.speed_commanded, rr.SeriesLines(names=f"R{rid} commanded"), static=True)
            before = self._faults.get(rid)
            if before != active:
                self._faults[rid] = active
                rec.log(paths.faults, rr.StateChange(state=",".join(active) or NO_FAULT))
                if active:
                    rec.log(paths.state, rr.TextLog(f"faults: {', '.join(active)}", level=rr.TextLogLevel.WARN))
                elif before is not None:
                    rec.log(paths.state, rr.TextLog("faults cleared", level=rr.TextLogLevel.INFO))
            if speed is not None:
                rec.log(paths.speed_commanded, rr.Scalars(float(speed)))
            if counters:
                # a series keeps its place: new counters are appended, a missing one is NaN
                keys = self._counter_keys.setdefault(rid, [])
                if not counters.keys() <= set(keys):
                    keys += [k for k in counters if k not in keys]
                    rec.log(paths.counters, rr.SeriesLines(names=[f"R{rid} {k}" for k in keys]), static=True)
                rec.log(paths.counters, rr.Scalars([float(counters.get(k, math.nan)) for k in keys]))

    # --- lifecycle -------------------------------------------------------------------------

    def close(self) -> None:
        """Flush (waiting at most ``flush_timeout`` s) and disconnect; later calls log nothing.

        If the flush times out (a viewer that went away) the unsent data is dropped;
        Rerun's gRPC client then still waits up to 5 s for the connection.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._rec.flush(timeout_sec=self.flush_timeout)
            except RuntimeError as exc:  # e.g. a viewer that went away
                _log.warning("telemetry %s: %s; dropping what was not sent", self.spec, exc)
            finally:
                self._rec.disconnect()

    def __enter__(self) -> RerunTelemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_telemetry(
    spec: str | TelemetrySpec,
    app_id: str = "locirl",
    recording_id: str | uuid.UUID | None = None,
    name: str | None = None,
    **options: Any,
) -> Telemetry:
    """The telemetry ``spec`` asks for: :class:`NullTelemetry` for ``off`` (Rerun not
    imported), else a :class:`RerunTelemetry`.

    :param recording_id: the run's id (from :func:`new_recording_id`, made by the
        simulator); None makes a fresh one, which only a stand-alone process should do.
    :param name: this process's part of the run (``"robot3"``); with ``save:PATH`` it
        selects the file (:func:`per_process_path`).  The simulator passes None.
    :param options: passed to :class:`RerunTelemetry` (``trail_period``, ``flush_timeout``,
        ``viewer_port``).
    :raises ValueError: for a malformed spec.
    :raises locirl_hw.extras.MissingExtra: when Rerun (the ``[telemetry]`` extra) is not installed.
    :raises ConnectionError: for ``connect:URL`` when nothing listens at the URL's port.
    :raises RuntimeError: for ``spawn`` when no viewer could be started.
    """
    parsed = parse_spec(spec)
    if not parsed.enabled:
        return NullTelemetry()
    from .extras import require

    require("telemetry", "telemetry")
    return RerunTelemetry(parsed, app_id=app_id, recording_id=recording_id, name=name, **options)


# --- a viewer of our own, on loopback ------------------------------------------------------------


def _listening(port: int, host: str = "127.0.0.1") -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def _check_reachable(url: str, timeout: float = 1.0) -> None:
    """Fail fast on a ``connect`` URL whose port nobody listens on.

    Rerun would block 5 s in ``connect_grpc`` and 5 s more at shutdown, then drop
    everything; a daemon should rather learn at once (and run without telemetry).
    """
    parts = urlsplit(url)
    if parts.port is None or parts.hostname is None:
        return  # the scheme's default port: let Rerun deal with it
    try:
        with socket.create_connection((parts.hostname, parts.port), timeout=timeout):
            return
    except OSError as exc:
        raise ConnectionError(
            f"telemetry connect:{url}: nothing answers on "
            f"{parts.hostname}:{parts.port} ({exc}); start a viewer there "
            f"(rerun --bind 127.0.0.1 --port {parts.port}) or use 'spawn'"
        ) from None


def _rerun_executable() -> str:
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).with_name("rerun")
        if exe.is_file():
            return str(exe)
    found = shutil.which("rerun")
    if found is None:
        raise RuntimeError("telemetry 'spawn': no rerun viewer executable found")
    return found


def spawn_viewer(
    port: int = DEFAULT_VIEWER_PORT, *, headless: bool = False, timeout: float = 15.0
) -> subprocess.Popen[bytes] | None:
    """Start a Rerun viewer listening on 127.0.0.1:``port`` unless one already listens there.

    Unlike ``rerun.spawn`` (whose viewer binds 0.0.0.0) the viewer is bound to
    loopback.  It runs detached (its own session) and outlives this process, like
    ``rerun.spawn``'s viewer.  Returns the process, or None if a viewer was running.

    :raises RuntimeError: if the viewer does not start listening within ``timeout``.
    """
    if _listening(port):
        return None
    cmd = [_rerun_executable(), "--bind", "127.0.0.1", "--port", str(port), "--expect-data-soon"]
    if headless:
        cmd.append("--headless")
    env = dict(os.environ, RERUN_APP_ONLY="true")
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + timeout
    while not _listening(port):
        if proc.poll() is not None:
            if _listening(port):  # another process of the run started its viewer there first
                return None
            raise RuntimeError(f"rerun viewer exited with code {proc.returncode} before listening on 127.0.0.1:{port}")
        if time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"rerun viewer did not listen on 127.0.0.1:{port} within {timeout} s")
        time.sleep(0.05)
    return proc
