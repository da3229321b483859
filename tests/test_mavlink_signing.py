"""MAVLink 2 signing against a real autopilot process, driven by pymavlink's own signing.

The autopilot starts without a key (signing off) and ``--signing-key FILE`` naming a file that
does not exist yet. A pymavlink ground station installs a key with SETUP_SIGNING, then checks:
unsigned, wrongly signed and replayed requests are refused with an answer, signed ones work,
SETUP_SIGNING cannot be changed unsigned, the key never shows in parameters, logs or status
texts, and the key and timestamp survive a restart.
"""
from __future__ import annotations

import math
import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from conftest import sitl_process, stop_process
from mavsdk_helpers import Gcs, _pname, start_autopilot

KEY = b"mavrace-signing-test-key-0123456"  # 32 bytes, easy to grep for
WRONG_KEY = b"not-the-key-of-this-vehicle-9876"
EPOCH_2015 = 1420070400
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def _ts() -> int:
    return int((time.time() - EPOCH_2015) * 100_000)


def _frame_timestamp(msg) -> int:
    lo, hi = struct.unpack("<IH", bytes(msg._msgbuf[-12:-6]))
    return lo + (hi << 32)


def _sign(gcs: Gcs, key: bytes, link_id: int = 1) -> None:
    s = gcs.mav.signing
    s.secret_key, s.sign_outgoing, s.link_id = key, True, link_id
    s.timestamp = max(s.timestamp, _ts())
    s.allow_unsigned_callback = None  # the vehicle's frames must be signed now


def _unsigned(sysid: int = 246, compid: int = 191):
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _ack(gcs: Gcs, data: bytes, command: int, tries: int = 3):
    for _ in range(tries):
        gcs.send_bytes(data)
        try:
            return gcs.recv(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                            1.0, "COMMAND_ACK")
        except AssertionError:
            continue
    raise AssertionError("no COMMAND_ACK")


def _armed(gcs: Gcs) -> bool:
    return bool(gcs.wait_vehicle().base_mode & ARMED)


def test_signing_rejects_unsigned_and_replayed_accepts_signed_and_keeps_the_key_secret(tmp_path):
    key_file, log_dir, params_file = (tmp_path / "signing.key", tmp_path / "log",
                                      tmp_path / "params.txt")
    args = ("--signing-key", str(key_file), "--log", str(log_dir), "--params-file",
            str(params_file), "-v")
    with sitl_process() as (_, port):
        v = start_autopilot(port, *args, stderr_file=tmp_path / "stderr.txt")
        g = Gcs(v.gcs)
        try:
            hb = g.wait_vehicle()
            assert not hb._signed and not key_file.exists()  # off by default
            g.start_heartbeat(0.5)
            assert g.param_set("COM_DISARM_PRFLT", -1.0).get_type() == "PARAM_VALUE"

            # The first SETUP_SIGNING may come unsigned (PX4); it turns signing on.
            g.send(g.mav.setup_signing_encode(1, 1, list(KEY), _ts()))
            g.recv(lambda m: m.get_type() == "STATUSTEXT" and "signing on" in str(m.text),
                   5.0, "signing on")
            data = key_file.read_bytes()
            assert data[:32] == KEY and len(data) == 40
            assert key_file.stat().st_mode & 0o077 == 0  # only the owner may read it
            _sign(g, KEY)
            hb = g.wait_vehicle()
            assert hb._signed, "the vehicle does not sign its frames"
            g.wait_ready()

            # Unsigned requests are refused, each with its answer.
            raw = _unsigned()
            ack = _ack(g, raw.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(raw),
                       ARM)
            assert ack.result == mavlink.MAV_RESULT_DENIED and not _armed(g)
            assert any("Unsigned COMMAND_LONG rejected" in t for t in g.texts())
            g.send_bytes(raw.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 4.0,
                                              mavlink.MAV_PARAM_TYPE_REAL32).pack(raw))
            err = g.recv_type("PARAM_ERROR", 3.0)
            assert err.error == mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED
            val = g.recv_type("PARAM_VALUE", 3.0, lambda m: _pname(m.param_id) == "MIS_TAKEOFF_ALT")
            assert val.param_value == 2.5
            g.send_bytes(raw.mission_count_encode(1, 1, 3, 0).pack(raw))
            mack = g.recv_type("MISSION_ACK", 3.0)
            assert mack.type == mavlink.MAV_MISSION_DENIED
            # reads too: refused with an answer, and the value is not given away
            n = len(g.log)
            g.send_bytes(raw.param_request_read_encode(1, 1, b"MPC_XY_P", -1).pack(raw))
            assert g.recv_type("PARAM_ERROR", 3.0).error == \
                mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED
            g.send_bytes(raw.mission_request_list_encode(1, 1, 0).pack(raw))
            assert g.recv_type("MISSION_ACK", 3.0).type == mavlink.MAV_MISSION_DENIED
            assert not any(t == "PARAM_VALUE" and _pname(m.param_id) == "MPC_XY_P"
                           for t, m, _ in g.log[n:])
            # Signed with another key: refused the same way.
            other = _unsigned()
            other.signing.secret_key, other.signing.sign_outgoing = WRONG_KEY, True
            other.signing.timestamp, other.signing.link_id = _ts(), 1
            ack = _ack(g, other.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
                       .pack(other), ARM)
            assert ack.result == mavlink.MAV_RESULT_DENIED and not _armed(g)

            # Signed: accepted. Then the very same bytes again, past the duplicate window.
            arm_bytes = g.send(g.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0))
            ack = g.recv(lambda m: m.get_type() == "COMMAND_ACK" and m.command == ARM, 3.0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED, g.texts()[-4:]
            assert _armed(g)
            ack = g.command(ARM, 0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and not _armed(g)
            time.sleep(1.2)  # commands.DUPLICATE_WINDOW_S: a replay is no retransmission
            ack = _ack(g, arm_bytes, ARM)
            assert ack.result == mavlink.MAV_RESULT_DENIED, "a replayed signed arm was obeyed"
            assert not _armed(g)
            assert g.param_set("MIS_TAKEOFF_ALT", 3.0).param_value == 3.0  # signed set works

            # A new key must be signed with the current one: unsigned it is refused.
            g.send_bytes(raw.setup_signing_encode(1, 1, list(WRONG_KEY), _ts()).pack(raw))
            g.recv(lambda m: m.get_type() == "STATUSTEXT" and "SETUP_SIGNING rejected" in
                   str(m.text), 3.0, "SETUP_SIGNING rejected")
            assert key_file.read_bytes()[:32] == KEY
            assert g.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                             mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == 0

            # The key is no parameter.
            g.send(g.mav.param_request_list_encode(1, 1))
            values = {}
            deadline = time.monotonic() + 10
            count = None
            while time.monotonic() < deadline and (count is None or len(values) < count):
                for m in g.poll(0.1):
                    if m.get_type() == "PARAM_VALUE":
                        values[_pname(m.param_id)] = m.param_value
                        count = m.param_count
            assert count and len(values) == count, (len(values), count)
            assert [n for n in values if "SIGN" in n] == ["MAV_SIGN_CFG"]
            wire = {struct.pack("<f", x) for x in values.values() if not math.isnan(x)}
            assert not any(KEY[i:i + 4] in wire for i in range(29))
            last_ts = max(_frame_timestamp(m) for t, m, _ in g.log if getattr(m, "_signed", 0))
        finally:
            g.stop_heartbeat()
            stop_process(v.proc)
        stderr = (tmp_path / "stderr.txt").read_text(errors="replace")
        assert "signing key installed" in stderr  # the log says so, without the key
        secrets = (KEY, KEY.hex().encode(), KEY.hex().upper().encode())
        texts = "\n".join(g.texts()).encode()
        for blob in [stderr.encode(), texts] + [p.read_bytes() for p in log_dir.iterdir()] + [
                params_file.read_bytes() if params_file.exists() else b""]:
            assert not any(s in blob for s in secrets), "the signing key leaked"
        saved_ts = struct.unpack("<Q", key_file.read_bytes()[32:])[0]
        assert saved_ts >= last_ts  # a restart cannot reuse a timestamp

        # Restart with the same key file: signing is on from the start.
        g.forget_vehicle()
        v = start_autopilot(port, *args[:2], gcs=v.gcs)
        try:
            hb = g.wait_vehicle()
            assert hb._signed and _frame_timestamp(hb) > saved_ts
            ack = _ack(g, raw.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(raw),
                       ARM)
            assert ack.result == mavlink.MAV_RESULT_DENIED
            ack = g.command(mavlink.MAV_CMD_REQUEST_MESSAGE,
                            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert v.alive()
        finally:
            g.close()
            stop_process(v.proc)
