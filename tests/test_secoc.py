"""SecOC (drivers.secoc): authenticated frames, freshness across restarts, the gate's verdicts."""

from __future__ import annotations

import json
import os
from pathlib import Path

import can
import pytest

from drivers.codec import Codec
from drivers.endpoint import FrameSender
from drivers.errors import ConfigError, TransportError
from drivers.messages import Authenticator, GoalSet, Sync, WheelCommand, WheelMode
from drivers.secoc import (
    AUTH_ID_OFFSET,
    HELD_FRAMES,
    HOLD_TIMEOUT,
    SECURED,
    FreshnessStore,
    Mac,
    SecOCGate,
    SecOCSigner,
    SecuredSink,
    auth_name,
    parse_key,
)

KEY = bytes(range(1, 17))
OTHER_KEY = bytes(range(2, 18))


class Recorder:
    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def send(self, msg: can.Message) -> None:
        self.frames.append(msg)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _signed(records, key=KEY, store=None) -> list[can.Message]:
    codec = Codec()
    out = Recorder()
    sender = FrameSender(codec, SecuredSink(out, SecOCSigner(codec.protocol, key, store)))
    for r in records:
        sender.send(r)
    return out.frames


def _gate(key=KEY, clock=None) -> SecOCGate:
    return SecOCGate(Codec().protocol, key, clock=clock or Clock())


CMD = WheelCommand((1.0, -2.0, 3.0, 0.0), WheelMode.VELOCITY)


def test_rfc4493_known_answer() -> None:
    # AES-CMAC example 2 of RFC 4493: the primitive under the truncated MAC
    mac = Mac(bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c"))
    c = mac._base.copy()
    c.update(bytes.fromhex("6bc1bee22e409f96e93d7e117393172a"))
    assert c.finalize().hex() == "070a16b46b4d4144f79bdd9dd04a287c"


def test_every_secured_message_has_its_authenticator_in_the_dbc() -> None:
    protocol = Codec().protocol
    for name in SECURED:
        spec, auth = protocol.spec(name), protocol.spec(auth_name(name))
        assert auth.frame_id == spec.frame_id + AUTH_ID_OFFSET
        assert auth.sender == spec.sender and auth.period is None and auth.layout is None


def test_secured_frames_are_followed_by_their_authenticator_and_pass_the_gate() -> None:
    frames = _signed([CMD, Sync(7)])
    assert [m.arbitration_id for m in frames] == [0x203, 0x213, 0x080, 0x090]
    auth = Codec().decode(frames[1])
    assert isinstance(auth, Authenticator) and auth.freshness == 1
    gate = _gate()
    assert gate.admit(frames[0]) == ()  # held until authenticated
    assert gate.admit(frames[1]) == (frames[0],)
    assert gate.admit_all(frames[2:]) == [frames[2]]
    assert gate.counters.verified == 2 and gate.counters.rejected() == 0


def test_unsecured_frames_pass_at_once() -> None:
    msg = can.Message(arbitration_id=0x701, data=bytes(8), is_extended_id=False)
    assert _gate().admit(msg) == (msg,)


def test_a_replay_is_stale_and_a_wrong_key_fails_its_mac() -> None:
    frames = _signed([CMD, CMD])
    gate = _gate()
    assert len(gate.admit_all(frames)) == 2
    assert gate.admit_all(frames) == []  # the same four frames again
    assert gate.counters.stale == 2
    forged = _signed([GoalSet(2, 0.0, 0.0)], key=OTHER_KEY)
    assert gate.admit_all(forged) == []
    assert gate.counters.mac_failures == 1


def test_a_frame_without_authenticator_is_never_used_and_is_counted() -> None:
    clock = Clock()
    gate = _gate(clock=clock)
    plain = Codec().encode(GoalSet(2, 0.0, 0.0), 2)  # right CRC and counter, no authenticator
    assert gate.admit_all([plain]) == []
    clock.t = HOLD_TIMEOUT / 2
    assert gate.expire() == 0
    clock.t = 2 * HOLD_TIMEOUT
    assert gate.expire() == 1
    assert gate.counters.unauthenticated == 1 and gate.counters.rejected() == 1


def test_frames_injected_before_the_authenticator_do_not_push_the_genuine_one_out() -> None:
    genuine, auth = _signed([CMD])
    codec = Codec()
    injected = [codec.encode(WheelCommand((9.0, 9.0, 9.0, 0.0), WheelMode.VELOCITY), c) for c in range(HELD_FRAMES - 1)]
    gate = _gate()
    assert gate.admit_all([genuine, *injected, auth]) == [genuine]
    assert gate.counters.verified == 1


def test_the_mac_covers_the_data_the_identifier_and_the_freshness() -> None:
    genuine, auth = _signed([CMD])
    gate = _gate()
    tampered = can.Message(
        arbitration_id=0x203, data=bytes([genuine.data[0] ^ 1]) + genuine.data[1:], is_extended_id=False
    )
    assert gate.admit_all([tampered, auth]) == []
    fv_bumped = bytearray(auth.data)
    fv_bumped[0] += 1
    assert gate.admit_all([genuine, can.Message(arbitration_id=0x213, data=fv_bumped, is_extended_id=False)]) == []
    assert gate.counters.mac_failures == 2
    short = can.Message(arbitration_id=0x213, data=auth.data[:4], is_extended_id=False)
    assert gate.admit(short) == () and gate.counters.malformed == 1


def test_freshness_values_are_never_reused_across_a_restart(tmp_path: Path) -> None:
    path = tmp_path / "fv.json"
    store = FreshnessStore(path, block=8)
    used = [store.next("BASE_WheelCmd") for _ in range(11)]
    assert used == list(range(1, 12))
    assert json.loads(path.read_text())["reserved"]["BASE_WheelCmd"] == 17
    again = FreshnessStore(path, block=8)  # a restart (or a crash after the 11th frame)
    assert again.next("BASE_WheelCmd") > max(used)
    # a receiver that saw the first run's frames accepts the restarted sender's
    gate = _gate()
    first = _signed([CMD], store=FreshnessStore(tmp_path / "a.json"))
    assert gate.admit_all(first) == [first[0]]
    second = _signed([CMD], store=FreshnessStore(tmp_path / "a.json"))
    assert gate.admit_all(second) == [second[0]]
    # without a file a restarted sender starts at 1 again: refused as stale
    assert gate.admit_all(_signed([CMD])) == [] and gate.counters.stale == 1


@pytest.mark.parametrize(
    "content, why",
    [("{", "cannot be read"), ('{"reserved": {"SYNC": -1}}', "expected"), ('{"reserved": [1]}', "expected")],
)
def test_a_damaged_freshness_file_is_refused_not_replaced(tmp_path: Path, content: str, why: str) -> None:
    path = tmp_path / "fv.json"
    path.write_text(content)
    with pytest.raises(ConfigError, match=why):
        FreshnessStore(path)
    assert path.read_text() == content


def test_a_freshness_file_that_is_a_directory_or_unwritable(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not a regular file"):
        FreshnessStore(tmp_path)
    store = FreshnessStore(tmp_path / "missing" / "fv.json")
    with pytest.raises(TransportError, match="cannot write"):
        store.next("SYNC")


def test_a_failed_reservation_sends_no_authenticator() -> None:
    class Full(FreshnessStore):
        def next(self, name: str) -> int:
            raise TransportError("disk full")

    codec = Codec()
    out = Recorder()
    sender = FrameSender(codec, SecuredSink(out, SecOCSigner(codec.protocol, KEY, Full())))
    assert sender.send(CMD) is None and sender.send_failures == 1
    assert [m.arbitration_id for m in out.frames] == [0x203]  # the receiver never uses it


@pytest.mark.parametrize("text", ["", "00" * 16, "zz" * 16, "ab" * 15, "ab" * 17])
def test_bad_keys_are_refused(text: str) -> None:
    with pytest.raises(ConfigError):
        parse_key(text)


def test_keys_parse() -> None:
    assert parse_key(KEY.hex()) == KEY
    assert parse_key("0x" + KEY.hex().upper()) == KEY
    assert parse_key(os.urandom(16).hex()) != KEY
