"""Pure tests of the datagram framing and the signing policy (no sockets, no processes):
autopilot/mavlink/framing.py, signing.py, and the QGC WPL files of race_encoding.py."""
from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import common as mav

from autopilot.mavlink.framing import MAX_FRAMES, decode_datagram
from autopilot.mavlink.race_encoding import (MissionEncodingError, items_from_qgc_wpl, qgc_wpl,
                                             race_to_items)
from autopilot.mavlink.signing import (SigningKeyError, SigningPolicy, load_key_file,
                                       save_key_file, timestamp_10us)
from autopilot.mission import race_mission_from_course
from autopilot.params import ParamStore
from missions.course import load_course

KEY = bytes(range(1, 33))


def _enc(sysid=200, key=None, ts=None):
    e = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        e.signing.secret_key, e.signing.sign_outgoing = key, True
        e.signing.link_id, e.signing.timestamp = 3, ts if ts is not None else timestamp_10us(
            1.8e9)
    return e


def _dec():
    return mav.MAVLink(None, srcSystem=1, srcComponent=1)


def _ping(e, seq=1):
    return e.ping_encode(123, seq, 0, 0).pack(e)


def test_frames_behind_junk_and_several_per_datagram_are_found():
    e = _enc()
    data = b"\x00\x01garbage\xfd\x05" + _ping(e, 1) + b"\xfe" + _ping(e, 2) + _ping(e, 3)
    out = decode_datagram(_dec(), data)
    assert [m.seq for m in out.messages] == [1, 2, 3]
    assert out.rejected >= 2


def test_a_truncated_frame_never_swallows_the_next_datagram():
    e, d = _enc(), _dec()
    full = _ping(e, 9)
    assert decode_datagram(d, full[:-3]).messages == []  # cut: rejected, nothing kept
    assert [m.seq for m in decode_datagram(d, full).messages] == [9]


def test_bad_crc_resynchronises_and_finds_the_frame_inside():
    e = _enc()
    good = _ping(e, 4)
    bad = bytearray(_ping(e, 5))
    bad[-1] ^= 0xFF
    out = decode_datagram(_dec(), bytes(bad[:12]) + good)  # a corrupt header, then a frame
    assert [m.seq for m in out.messages] == [4]


def test_unwanted_ids_are_crc_checked_and_skipped():
    e = _enc()
    data = e.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(e) + _ping(e, 7)
    out = decode_datagram(_dec(), data, wanted=frozenset({mav.MAVLINK_MSG_ID_PING}))
    assert [m.get_type() for m in out.messages] == ["PING"] and out.ignored == 1


def test_work_per_datagram_is_bounded():
    e = _enc()
    many = _ping(e) * (MAX_FRAMES + 20)
    assert len(decode_datagram(_dec(), many).messages) == MAX_FRAMES
    hostile = bytes([0xFD, 0xF0, 0x00]) * 3000  # markers everywhere, lengths that lie
    out = decode_datagram(_dec(), hostile)
    assert out.messages == [] and out.rejected <= 20


def test_a_forged_signed_frame_cannot_lock_out_the_real_sender():
    """pymavlink records a stream's timestamp before checking the signature; a frame with a
    wrong key and a far-future timestamp must not make the real sender's frames replays."""
    d = _dec()
    d.signing.secret_key = KEY
    t0 = timestamp_10us(1.8e9)
    d.signing.timestamp = t0
    forged = _enc(key=b"x" * 32, ts=t0 + 10 ** 9)
    assert decode_datagram(d, _ping(forged)).messages == []
    real = _enc(key=KEY, ts=t0 + 5)
    out = decode_datagram(d, _ping(real, 8))
    assert [m.seq for m in out.messages] == [8] and out.messages[0]._signed
    replay = _ping(real, 8)
    assert decode_datagram(d, replay).messages  # a new timestamp: fine
    assert decode_datagram(d, replay).messages == []  # the same bytes again: a replay


def test_signing_policy_setup_and_refusals(tmp_path):
    params = ParamStore()
    pol = SigningPolicy(params, tmp_path / "k.bin")
    assert not pol.active
    msg = mav.MAVLink_setup_signing_message(1, 1, list(KEY), 5)
    msg._signed = False
    assert pol.setup(msg, armed=True, unix_s=1.8e9)[0] is False  # never while armed
    ok, text = pol.setup(msg, armed=False, unix_s=1.8e9)
    assert ok and pol.active and "signing on" in text and KEY.hex() not in text
    key, ts = load_key_file(tmp_path / "k.bin")
    assert key == KEY and ts >= timestamp_10us(1.8e9)
    assert pol.setup(msg, armed=False, unix_s=1.8e9)[0] is False  # unsigned change refused
    unsigned_cmd = mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    unsigned_cmd._signed = False
    assert not pol.accepts(unsigned_cmd)
    hb = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    hb._signed = False
    assert pol.accepts(hb)
    params.set("MAV_SIGN_CFG", 0)
    pol.refresh()
    assert not pol.active and pol.accepts(unsigned_cmd) and pol.state.secret_key is None
    off = mav.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)
    off._signed = False
    assert pol.setup(off, armed=False, unix_s=1.8e9)[0]  # MAV_SIGN_CFG 0: unsigned allowed
    assert not pol.has_key and not (tmp_path / "k.bin").exists()


@pytest.mark.parametrize("content, match", [
    (b"short", "32-byte key"), (b"\0" * 32, "all-zero"), (b"zz" * 32, "32-byte key")])
def test_bad_key_files_name_the_problem(tmp_path, content, match):
    f = tmp_path / "key"
    f.write_bytes(content)
    with pytest.raises(SigningKeyError, match=match):
        load_key_file(f)


def test_key_file_formats(tmp_path):
    f = tmp_path / "key"
    f.write_text(KEY.hex() + "\n")
    assert load_key_file(f) == (KEY, 0)
    save_key_file(f, KEY, 12345)
    assert load_key_file(f) == (KEY, 12345) and len(f.read_bytes()) == 40
    assert struct.unpack("<Q", f.read_bytes()[32:])[0] == 12345


def test_qgc_wpl_round_trip_and_errors():
    course = load_course("circle8")
    items, _ = race_to_items(race_mission_from_course(course), course.origin)
    text = qgc_wpl(items)
    assert text.startswith("QGC WPL 110\n") and items_from_qgc_wpl(text) == items
    with pytest.raises(MissionEncodingError, match="not a QGC WPL 110"):
        items_from_qgc_wpl("hello\n")
    with pytest.raises(MissionEncodingError, match="line 2: 12 fields"):
        items_from_qgc_wpl("QGC WPL 110\n0 1 2\n")
