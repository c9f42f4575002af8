"""Score tables: quantisation, the file format's checks, and one controller semantics in two code paths."""

import math

import numpy as np
import pytest

from locirl_hw import encoding as enc
from locirl_hw.controllers.layered import LayeredController
from locirl_hw.observation import ChannelReport, Observation, Reception
from locirl_hw.params import PhysicalParams
from locirl_hw.pipeline import DeploymentRules
from locirl_hw.tables.format import TableFileError, TableMeta, load_tables, save_tables
from locirl_hw.tables.policy import roulette
from locirl_hw.tables.scores import N_SITUATIONS, ScoreTables, hides_beyond, initial_scores


def random_tables(seed=0, visited_fraction=0.7):
    rng = np.random.default_rng(seed)
    t = ScoreTables.fresh()
    t.scores[:] = rng.gamma(0.3, 30.0, t.scores.shape).astype(np.float32)
    t.scores[rng.random(N_SITUATIONS) < 0.02] = 0.0  # some all-zero rows
    t.visited[:] = rng.random(N_SITUATIONS) < visited_fraction
    return t


def meta():
    return TableMeta(physical=PhysicalParams().to_dict(), learning={}, seed=1, steps_per_layer=[1, 2, 3, 4])


def test_initial_scores_formula():
    s = initial_scores()
    for b in range(32):
        assert s[b] == 10.0 * (enc.behaviour_speed(b) + 1)
    assert s[enc.STOP] > 0  # stop is selectable


def test_quantisation_keeps_ratios_and_selectability():
    t = random_tables()
    q = t.quantised()
    assert q.scores.dtype == np.uint8
    assert ((t.scores > 0) == (q.scores > 0)).all()
    row = int(np.argmax(t.scores.max(axis=1)))
    ratio_f = t.scores[row] / t.scores[row].sum()
    ratio_q = q.scores[row] / q.scores[row].sum()
    assert np.abs(ratio_f - ratio_q).max() < 0.02
    assert (q.greedy_choices() == t.greedy_choices())[t.scores.max(axis=1) > 0].mean() > 0.98


def test_file_round_trip_and_size(tmp_path):
    t = random_tables()
    p = save_tables(tmp_path / "t.lcrt", t, meta())
    assert p.stat().st_size <= 4_500_000
    back = load_tables(p)
    assert (back.scores == t.quantised().scores).all()
    assert (back.visited == t.visited).all()
    assert back.scores.nbytes + (N_SITUATIONS + 7) // 8 <= 4_500_000  # one byte per score + one bit per row


def test_truncated_file_is_refused(tmp_path):
    p = save_tables(tmp_path / "t.lcrt", random_tables(), meta())
    data = p.read_bytes()
    for cut in (5, 20, len(data) // 2, len(data) - 1):
        bad = tmp_path / f"cut{cut}.lcrt"
        bad.write_bytes(data[:cut])
        with pytest.raises(TableFileError, match=str(bad)):
            load_tables(bad)


def test_corrupt_file_is_refused(tmp_path):
    p = save_tables(tmp_path / "t.lcrt", random_tables(), meta())
    data = bytearray(p.read_bytes())
    data[-5000] ^= 0x01
    p.write_bytes(bytes(data))
    with pytest.raises(TableFileError, match="sha256"):
        load_tables(p)


def test_incompatible_parameters_are_refused(tmp_path):
    p = save_tables(tmp_path / "t.lcrt", random_tables(), meta())
    with pytest.raises(TableFileError, match="learned for comm_range=1.2, runtime has comm_range=1.0"):
        load_tables(p, PhysicalParams(comm_range=1.0))  # a ring shorter than the tables learned for
    with pytest.raises(TableFileError, match="obstacle_range"):
        load_tables(p, PhysicalParams(obstacle_range=0.8))


def test_tables_learned_for_a_shorter_ring_range_load_with_it_as_their_range(tmp_path):
    p = save_tables(tmp_path / "t.lcrt", random_tables(), meta())
    assert load_tables(p).learned_range == pytest.approx(1.2)
    farther = load_tables(p, PhysicalParams(comm_range=2.0))  # they will be shown robots within 1.2 m
    assert farther.learned_range == pytest.approx(1.2)
    assert hides_beyond(farther.learned_range, 2.0) and not hides_beyond(farther.learned_range, 1.2)
    assert farther.quantised().learned_range == farther.only_layers(1).learned_range == pytest.approx(1.2)
    assert not hides_beyond(ScoreTables.fresh().learned_range, 1.2)  # learning: any range
    with pytest.raises(TableFileError, match="cannot read"):
        load_tables(tmp_path / "missing.lcrt")
    (tmp_path / "x.lcrt").write_bytes(b"hello world, not a table")
    with pytest.raises(TableFileError, match="magic"):
        load_tables(tmp_path / "x.lcrt")


def random_observation(rng):
    ch = []
    for _ in range(8):
        r = rng.random()
        if r < 0.6:
            ch.append(ChannelReport())
        elif r < 0.75:
            ch.append(ChannelReport(Reception.OBSTACLE, 1))
        else:
            ch.append(
                ChannelReport(
                    Reception.ROBOT, int(rng.integers(2, 9)), int(rng.integers(0, 8)), int(rng.integers(0, 4))
                )
            )
    return Observation(
        tuple(ch), int(rng.integers(0, 8)), int(rng.integers(0, 4)), float(rng.uniform(-math.pi, math.pi)), 2.0
    )


def test_unvisited_rows_pass_the_slowest_input_through():
    t = ScoreTables.fresh()
    t.visited[:] = False
    # the robot ahead moves: the shield would stop
    ctl = LayeredController(t.quantised(), rules=DeploymentRules(shield=False))
    ch = [ChannelReport()] * 8
    ch[0] = ChannelReport(Reception.ROBOT, 2, 0, 3)
    o = Observation(tuple(ch), 0, 3, 0.0, 3.0)
    d = ctl.decide(o)
    # nothing visited: every layer passes through, so the robot heads for the goal at full speed
    assert d.behaviour == enc.behaviour_index(0, 3)


def test_all_zero_row_stops():
    t = ScoreTables.fresh()
    t.visited[:] = True
    t.scores[:] = 0.0
    ctl = LayeredController(t, greedy=False)
    o = Observation((ChannelReport(),) * 8, 0, 3, 0.0, 3.0)
    assert ctl.decide(o).behaviour == enc.STOP
    assert roulette(np.zeros((3, 32), np.float32), np.random.default_rng(0)).tolist() == [enc.STOP] * 3


def test_roulette_follows_the_ratios():
    rng = np.random.default_rng(0)
    row = np.zeros(32, np.float32)
    row[[3, 7, 20]] = [1.0, 2.0, 7.0]
    picks = roulette(np.repeat(row[None], 20000, axis=0), rng)
    freq = np.bincount(picks, minlength=32) / picks.size
    assert set(np.flatnonzero(freq)) == {3, 7, 20}
    assert abs(freq[20] - 0.7) < 0.02 and abs(freq[3] - 0.1) < 0.02


@pytest.mark.parametrize(
    "header, reason",
    [
        (b'{"physical": {"cycle": 1' + b"0" * 400 + b"}}", "params.cycle: an integer too large for a float"),
        (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
        (b'{"seed": ' + b"1" * 5000 + b"}", "Exceeds the limit (4300 digits) for integer string conversion"),
        (b"\xff", "'utf-8' codec can't decode byte 0xff in position 0"),
    ],
)
def test_a_header_json_cannot_hold_is_refused(tmp_path, header, reason):
    """JSON the parser cannot hold (too deep, too long an integer) or the parameters cannot
    (an integer no float holds) is a corrupt header, not the parser's own exception."""
    import struct

    from locirl_hw.tables.format import MAGIC

    p = tmp_path / "t.lcrt"
    p.write_bytes(MAGIC + struct.pack("<I", len(header)) + header)
    with pytest.raises(TableFileError) as info:
        load_tables(p)
    assert str(info.value).startswith(f"{p}: corrupt header: {reason}")


def test_the_header_is_covered_by_its_hash_and_checked(tmp_path):
    import json
    import struct

    from locirl_hw.tables.format import MAGIC, read_header, table_info

    p = save_tables(tmp_path / "t.lcrt", random_tables(), meta())
    data = bytearray(p.read_bytes())
    (hlen,) = struct.unpack_from("<I", data, 8)
    at = data.index(b'"seed": ') + 8  # one digit of the metadata changed: a bit flip that stays valid JSON
    data[at] = ord("7") if data[at] != ord("7") else ord("8")
    flipped = tmp_path / "flipped.lcrt"
    flipped.write_bytes(bytes(data))
    with pytest.raises(TableFileError, match="header_sha256"):
        load_tables(flipped)

    header, payload = read_header(p)

    def rewrite(name, change):
        h = dict(header)
        change(h)
        h.pop("header_sha256")  # as an older file, or one whose header hash was recomputed by hand
        raw = json.dumps(h, sort_keys=True).encode()
        q = tmp_path / name
        q.write_bytes(MAGIC + struct.pack("<I", len(raw)) + raw + payload)
        return q

    nan = rewrite("nan.lcrt", lambda h: h.__setitem__("physical", {**h["physical"], "cycle": float("nan")}))
    with pytest.raises(TableFileError, match="cycle"):
        load_tables(nan)
    bad = rewrite("bad.lcrt", lambda h: h.__setitem__("physical", [1, 2]))
    with pytest.raises(TableFileError, match="physical"):
        table_info(bad)
    old = rewrite("old.lcrt", lambda h: None)  # no header hash: still read
    assert load_tables(old).scores.shape == load_tables(p).scores.shape
