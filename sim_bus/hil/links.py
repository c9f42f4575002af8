"""One robot's CAN bus as the simulator holds it: its devices, SYNC, goals and answer state."""

from __future__ import annotations

from collections import deque

import can

from drivers.codec import Codec
from drivers.endpoint import FrameReceiver, FrameSink
from drivers.messages import Heartbeat, RuntimeState
from drivers.node import GoalSender, SyncProducer
from drivers.secoc import SecOCSigner, SecuredSink
from locirl_hw.observation import ChannelReport

from ..emulators import RobotDevices
from .options import HilError

_HB_NAME = "HEARTBEAT_RUNTIME"


def open_bus(interface: str, channel: str) -> can.BusABC:
    """A python-can bus, or :class:`HilError` naming the interface and channel."""
    try:
        return can.Bus(interface=interface, channel=channel, ignore_config=True)
    except (OSError, can.CanError, ValueError) as exc:
        hint = (
            " (this kernel has no SocketCAN vcan interfaces: use bus 'virtual' or 'socketcand')"
            if interface == "socketcan"
            else ""
        )
        raise HilError(f"cannot open {interface} channel {channel}: {exc}{hint}") from exc


class RobotLink:
    """One robot's bus as the simulator holds it: devices, SYNC, goal sender, answer state."""

    def __init__(
        self,
        index: int,
        robot_id: int,
        channel: str,
        bus: can.BusABC,
        sniffer: can.BusABC | None,
        devices: RobotDevices,
        codec: Codec,
        *,
        secoc_key: bytes | None = None,
    ) -> None:
        self.index = index
        self.robot_id = robot_id
        self.channel = channel
        self.bus = bus
        self.sniffer = sniffer
        self.devices = devices
        #: the robot bus's SecOC key (None: off); the daemon's config gets it too
        self.secoc_key = secoc_key
        sink: FrameSink = bus if secoc_key is None else SecuredSink(bus, SecOCSigner(codec.protocol, secoc_key))
        self.sync = SyncProducer(sink, codec=codec)
        self.goals = GoalSender(sink, codec=codec)
        self.hb_rx = FrameReceiver(codec, (_HB_NAME,))
        self.hb_id = codec.protocol.spec(_HB_NAME).frame_id
        self.heartbeat: Heartbeat | None = None
        self.heartbeat_wall: float | None = None
        self.logger: can.Listener | None = None
        self.misses = 0
        self.got_hb = self.got_cmd = self.got_cfg = False
        self.report_wall: float | None = None  # real time: last LOCISS window sent (wall)
        self.waiting_command = False
        self.window: tuple[ChannelReport, ...] | None = None  # the latest sensed window
        #: frames read from this bus and not yet handed to the devices (frame, wall time of
        #: arrival), filled by the bus's reader thread; bounded (HilSimulator.RX_QUEUE_FRAMES)
        self.rx: deque[tuple[can.Message, float]] = deque()
        #: frames dropped because ``rx`` was full (the devices' receive FIFO overran)
        self.rx_overruns = 0

    def reset_step(self) -> None:
        self.got_hb = self.got_cmd = self.got_cfg = False

    def answered(self) -> bool:
        """Lock-step: this robot has answered the current SYNC."""
        if not self.got_hb:
            return False
        hb = self.heartbeat
        if hb is not None and hb.state in (RuntimeState.ACTIVE, RuntimeState.SAFE_STOP):
            return self.got_cmd and self.got_cfg
        return True
