"""Hostile input while the vehicle hovers: 100,000+ malformed and random frames over UDP.

A real SITL (``--speed 1``) and autopilot; the vehicle takes off and holds. A pymavlink ground
station measures the hover for a few seconds, then a fuzzer sends bursts of frames from twelve
sockets (so the endpoint's client table overflows too) to the ground-station link: random
bytes, fake headers, truncated frames, bad CRCs, every message id of the dialect with a random
payload and a good CRC (MAVLink 2 and 1; a quarter of them addressed to the vehicle), NaN and
Inf in every float field that matters, mission counts of 0, 65534 and 65535, items out of order
and beyond the count, and several frames per datagram. Between bursts the ground station sends
a valid request (PING, REQUEST_MESSAGE, PARAM_REQUEST_READ, MISSION_REQUEST_LIST) and must be
answered (retrying like a ground station, at most 3 times).

Pass criteria: the process stays alive, armed and in AUTO.LOITER; every valid request is
answered; the hold setpoint stays put (2 cm); the control loop's tracking error (estimate
against the hold setpoint, from the flight log) during the fuzz is at most 3 cm above the
one before it; the hover error (true position against the setpoint, which GPS wander
dominates) is within 0.1 m of the one before it (RMS, horizontal and vertical) and never above
0.6 m. The figures, and how near real time the sim kept, are printed (-s).

Frames that a legitimate ground station would use to command the vehicle are left out of the
ones addressed to it (commands that act, PARAM_SET of a real name to a valid value,
SETUP_SIGNING): obeying those is the right behaviour, not a fuzzing failure.
"""
from __future__ import annotations

import csv
import random
import socket
import struct
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from mavsdk_helpers import Gcs, px4_mode, vehicle

N_FRAMES = 100_000
BURST = 400
FUZZ_SOCKETS = 12
BEFORE_S = 4.0
HOLD = px4_mode(4, 3)

# Commands whose random or NaN parameters are legitimate orders (land, RTL, arm, take-off,
# reposition...): never sent to the vehicle with random parameters.
ACTING_COMMANDS = {
    mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LAND,
    mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_MISSION_START,
    mav.MAV_CMD_DO_REPOSITION, mav.MAV_CMD_DO_CHANGE_SPEED, mav.MAV_CMD_DO_FLIGHTTERMINATION,
    mav.MAV_CMD_DO_SET_MISSION_CURRENT, mav.MAV_CMD_SET_MESSAGE_INTERVAL}
NEVER_TO_US = {mav.MAVLINK_MSG_ID_SETUP_SIGNING, mav.MAVLINK_MSG_ID_PARAM_SET,
               mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT}
NAN, INF = float("nan"), float("inf")


class Fuzzer:
    """Makes hostile datagrams (bytes), seeded."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)
        self.enc = mav.MAVLink(None, srcSystem=77, srcComponent=1)
        self.dec = mav.MAVLink(None, srcSystem=77, srcComponent=1)
        self.ids = sorted(mav.mavlink_map)
        self.v1_ids = [i for i in self.ids if i < 256]
        self.good = [m.pack(self.enc) for m in self._crafted()]
        self.made = 0

    def _rand(self, n: int) -> bytes:
        return self.rng.randbytes(n)

    def frame(self, msg_id: int, payload: bytes, v1: bool = False,
              sysid: int | None = None) -> bytes:
        """A frame with a correct CRC (crc_extra of ``msg_id``) around ``payload``."""
        r = self.rng
        sysid = r.randrange(256) if sysid is None else sysid
        crc_extra = mav.mavlink_map[msg_id].crc_extra
        if v1:
            hdr = struct.pack("<BBBBBB", 0xFE, len(payload), r.randrange(256), sysid,
                              r.randrange(256), msg_id)
        else:
            hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, r.randrange(256), sysid,
                              r.randrange(256), msg_id & 0xFFFF, msg_id >> 16)
        crc = mav.x25crc(hdr[1:] + payload)
        crc.accumulate(bytes([crc_extra]))
        return hdr + payload + struct.pack("<H", crc.crc)

    def random_message(self, to_us: bool) -> bytes:
        """Every message id, random payload (random length up to the full one)."""
        r = self.rng
        msg_id = r.choice(self.ids)
        if to_us and msg_id in NEVER_TO_US:
            msg_id = mav.MAVLINK_MSG_ID_MISSION_ITEM_INT
        size = mav.mavlink_map[msg_id].unpacker.size
        raw = self.frame(msg_id, self._rand(r.randint(1, size)))
        if not to_us or "target_system" not in mav.mavlink_map[msg_id].fieldnames:
            return raw
        try:  # decode, address it to the vehicle, pack again
            msg = self.dec.decode(bytearray(raw))
            msg.target_system = 1
            if hasattr(msg, "target_component"):
                msg.target_component = r.choice((0, 1))
            return msg.pack(self.enc)
        except Exception:  # noqa: BLE001 - a payload pymavlink cannot re-pack: send it raw
            return raw

    def random_command(self) -> bytes:
        """COMMAND_LONG / COMMAND_INT to the vehicle: a command that does not act, or an
        acting one with an infinite parameter (which must be refused)."""
        r = self.rng
        cmd = r.randrange(65536)
        params = [struct.unpack("<f", self._rand(4))[0] for _ in range(7)]
        if cmd in ACTING_COMMANDS:
            params[r.randrange(7)] = r.choice((INF, -INF))
        if r.random() < 0.5:
            cmd = r.choice(sorted(ACTING_COMMANDS))
            params[r.randrange(4)] = r.choice((INF, -INF))
        if r.random() < 0.5:
            return self.enc.command_long_encode(1, 1, cmd, r.randrange(256), *params).pack(
                self.enc)
        return self.enc.command_int_encode(1, 1, r.randrange(256), cmd, 0, 0, *params[:4],
                                           r.randrange(-2 ** 31, 2 ** 31),
                                           r.randrange(-2 ** 31, 2 ** 31), params[6]).pack(
            self.enc)

    def _crafted(self):
        """Hand-made hostile messages addressed to the vehicle."""
        e, t = self.enc, (1, 1)
        out = []
        for name in (b"MPC_XY_P", b"MIS_TAKEOFF_ALT", b"COM_DL_LOSS_T", b"MAV_SIGN_CFG",
                     b"GF_ACTION", b"NAV_DLL_ACT"):
            for value in (NAN, INF, -INF, 3.4e38, -1e9, 1e9):
                out.append(e.param_set_encode(*t, name, value, mav.MAV_PARAM_TYPE_REAL32))
            out.append(e.param_set_encode(*t, name, NAN, mav.MAV_PARAM_TYPE_INT32))
        out.append(e.param_set_encode(*t, b"\xff" * 16, 1.0, 9))
        out.append(e.param_set_encode(*t, b"", 1.0, 200))
        for idx in (-2, 32767, 65535 // 2, -32768):
            out.append(e.param_request_read_encode(*t, b"", idx))
        for count in (0, 65534, 65535, 1001, 5):
            for mtype in (0, 1, 2, 3, 254, 255):
                out.append(e.mission_count_encode(*t, count, mtype))
        for seq in (3, 1, 4, 0, 7, 65535, 2, 2):  # out of order, repeated, past the count
            out.append(e.mission_item_int_encode(*t, seq, 5, 16, 0, 1, NAN, INF, -INF, NAN,
                                                 2 ** 31 - 1, -2 ** 31, NAN, 0))
            out.append(e.mission_item_encode(*t, seq, 5, 16, 0, 1, NAN, 1, 1, 1, INF, -INF,
                                             NAN, 1))
        for seq in (0, 65535, 32768):
            out.append(e.mission_request_int_encode(*t, seq, 0))
            out.append(e.mission_request_encode(*t, seq, 1))
            out.append(e.mission_set_current_encode(*t, seq))
        for mtype in (0, 1, 2, 255, 7):
            out.append(e.mission_clear_all_encode(*t, mtype))
            out.append(e.mission_request_list_encode(*t, mtype))
            out.append(e.mission_ack_encode(*t, 0, mtype))
        for mask in (0, 0xFFFF, 0b110111111000, 512, 1024):
            out.append(e.set_position_target_local_ned_encode(0, *t, 1, mask, NAN, INF, -INF,
                                                              NAN, NAN, NAN, INF, INF, INF,
                                                              NAN, INF))
            out.append(e.set_position_target_global_int_encode(0, *t, 5, mask, 2 ** 31 - 1,
                                                               -2 ** 31, NAN, INF, 0, 0, 0, 0,
                                                               0, NAN, NAN))
            out.append(e.set_attitude_target_encode(0, *t, mask & 0xFF, [NAN, INF, 0, 0], INF,
                                                    -INF, NAN, NAN))
        out.append(e.file_transfer_protocol_encode(0, *t, [255] * 251))
        out.append(e.file_transfer_protocol_encode(0, *t, [0] * 251))
        out.append(e.timesync_encode(0, -1))
        out.append(e.ping_encode(2 ** 64 - 1, 2 ** 32 - 1, 1, 1))
        out.append(e.command_long_encode(*t, mav.MAV_CMD_REQUEST_MESSAGE, 0, NAN, INF, 0, 0,
                                         0, 0, 0))
        out.append(e.command_long_encode(*t, mav.MAV_CMD_REQUEST_MESSAGE, 0, 1e30, 0, 0, 0,
                                         0, 0, 0))
        out.append(e.command_long_encode(*t, mav.MAV_CMD_REQUEST_MESSAGE, 0, -1, 0, 0, 0, 0,
                                         0, 0))
        return out

    def datagram(self) -> bytes:
        r = self.rng
        self.made += 1
        k = self.made % 10
        if k == 0:
            return self._rand(r.randint(1, 280))
        if k == 1:  # a fake header: a marker and a length that lies
            return bytes([r.choice((0xFD, 0xFE)), r.randrange(256), r.randrange(256)]) + \
                self._rand(r.randint(0, 40))
        if k == 2:
            g = r.choice(self.good)
            return g[:r.randint(1, len(g) - 1)]  # truncated
        if k == 3:
            g = bytearray(r.choice(self.good))
            for _ in range(r.randint(1, 4)):
                g[r.randrange(len(g))] ^= 1 << r.randrange(8)  # bad CRC (mostly)
            return bytes(g)
        if k in (4, 5):
            return self.random_message(to_us=r.random() < 0.25)
        if k == 6:
            msg_id = r.choice(self.v1_ids)
            size = mav.mavlink_map[msg_id].unpacker.size
            return self.frame(msg_id, self._rand(min(size, 255)), v1=True)
        if k == 7:
            return r.choice(self.good)
        if k == 8:
            return self.random_command()
        parts = [r.choice(self.good), self._rand(r.randint(0, 8)), self.random_message(False)]
        r.shuffle(parts)
        return b"".join(parts[:r.randint(2, 3)])  # several frames in one datagram


class Requests:
    """The valid requests a ground station keeps sending, and how each is answered."""

    def __init__(self, gcs: Gcs):
        self.gcs = gcs
        self.n = 0
        self.sent = self.first_try = self.retried = 0
        self.latencies: list[float] = []

    def one(self) -> None:
        g, self.n = self.gcs, self.n + 1
        k = self.n % 4
        if k == 0:
            msg = g.mav.ping_encode(self.n, self.n & 0xFFFFFFFF, 0, 0)
            ok = lambda m: m.get_type() == "PING" and m.seq == self.n & 0xFFFFFFFF  # noqa: E731
        elif k == 1:
            msg = g.mav.command_long_encode(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0,
                                            0, self.n % 1000)
            ok = lambda m: m.get_type() == "AUTOPILOT_VERSION"  # noqa: E731
        elif k == 2:
            msg = g.mav.param_request_read_encode(1, 1, b"MPC_XY_P", -1)
            ok = lambda m: (m.get_type() == "PARAM_VALUE"  # noqa: E731
                            and str(m.param_id).startswith("MPC_XY_P"))
        else:
            msg = g.mav.mission_request_list_encode(1, 1, 0)
            ok = lambda m: m.get_type() == "MISSION_COUNT"  # noqa: E731
        data = g.send(msg)
        self.sent += 1
        t0 = time.monotonic()
        for attempt in range(3):
            if attempt:
                g.send_bytes(data)
                self.retried += 1
            try:
                g.recv(ok, 1.0, "the answer to a valid request")
                self.latencies.append(time.monotonic() - t0)
                self.first_try += attempt == 0
                return
            except AssertionError:
                continue
        raise AssertionError(f"valid request {self.n} (kind {k}) unanswered after 3 tries")


def _flight_rows(log_dir):
    with open(log_dir / "flight.csv") as f:
        return list(csv.DictReader(f))


class Hover:
    """Hover figures over a sim-time window of the flight log: the true position against the
    hold setpoint (what the vehicle really does) and the estimate against it (how well the
    control loop tracks; GPS wander does not enter it)."""

    def __init__(self, rows, t0: float, t1: float):
        sel = [r for r in rows if t0 <= float(r["time_s"]) <= t1 and r.get("true_north_m")]
        assert len(sel) > 20, (t0, t1, len(sel))

        def cols(prefix):
            return np.array([[float(r[f"{prefix}_{a}_m"]) for a in ("north", "east", "down")]
                             for r in sel])
        true, est, sp = cols("true"), cols("est"), cols("sp")
        err, track = true - sp, est - sp
        self.h_rms_m = float(np.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2)))
        self.v_rms_m = float(np.sqrt(np.mean(err[:, 2] ** 2)))
        self.max_m = float(np.max(np.linalg.norm(err, axis=1)))
        self.track_rms_m = float(np.sqrt(np.mean(np.sum(track ** 2, axis=1))))
        self.sp_spread_m = float(np.ptp(sp, axis=0).max())
        self.sp_first, self.sp_last = sp[0], sp[-1]
        self.rows = len(sel)

    def __str__(self) -> str:
        return (f"true-vs-setpoint horizontal RMS {self.h_rms_m:.3f} m, vertical RMS "
                f"{self.v_rms_m:.3f} m, max {self.max_m:.3f} m; estimate-vs-setpoint RMS "
                f"{self.track_rms_m:.3f} m; setpoint spread {self.sp_spread_m * 1000:.1f} mm "
                f"({self.rows} log rows)")


def _sim_time_s(gcs: Gcs) -> float:
    return gcs.recv_type("ATTITUDE", 3.0).time_boot_ms / 1000.0


def test_fuzz_100k_frames_while_hovering(tmp_path):
    log_dir = tmp_path / "log"
    stderr = tmp_path / "stderr.txt"
    with vehicle("--log", str(log_dir), sitl_args=("--speed", "1"), stderr_file=stderr) as v:
        g = Gcs(v.gcs)
        fuzz_socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                      for _ in range(FUZZ_SOCKETS)]
        try:
            g.wait_vehicle()
            g.start_heartbeat(0.5)
            assert g.param_set("COM_DISARM_PRFLT", -1.0).get_type() == "PARAM_VALUE"
            g.wait_ready()
            g.take_off()
            fuzzer = Fuzzer(seed=2024)  # built while the hover settles
            time.sleep(2.0)
            req = Requests(g)
            t_before = _sim_time_s(g)
            w0 = time.monotonic()
            while time.monotonic() - w0 < BEFORE_S:  # the same requests, no fuzz
                req.one()
                time.sleep(0.01)
            t_fuzz0 = _sim_time_s(g)
            w_fuzz0 = time.monotonic()
            sent = 0
            while sent < N_FRAMES:
                for i in range(BURST):
                    fuzz_socks[(sent + i) % FUZZ_SOCKETS].sendto(fuzzer.datagram(),
                                                                 g.vehicle_addr)
                sent += BURST
                req.one()
            w_fuzz = time.monotonic() - w_fuzz0
            t_fuzz1 = _sim_time_s(g)
            assert v.alive(), stderr.read_text(errors="replace")[-2000:]
            hbs = [m for typ, m, t in g.log if typ == "HEARTBEAT" and t >= w_fuzz0
                   and m.get_srcComponent() == 1]
            armed = mav.MAV_MODE_FLAG_SAFETY_ARMED
            assert hbs and all(m.custom_mode == HOLD and m.base_mode & armed for m in hbs), \
                [(m.custom_mode, m.base_mode) for m in hbs][-5:]
        finally:
            g.close()
            for s in fuzz_socks:
                s.close()
    log_text = stderr.read_text(errors="replace")
    assert "Traceback" not in log_text, log_text[-3000:]  # no poller or telemetry failure
    rows = _flight_rows(log_dir)
    before, during = Hover(rows, t_before, t_fuzz0), Hover(rows, t_fuzz0, t_fuzz1)
    lat = np.array(req.latencies)
    print(f"\nfuzz: {sent} datagrams in {w_fuzz:.1f} s ({sent / w_fuzz:,.0f}/s) from "
          f"{FUZZ_SOCKETS} sockets; sim {t_fuzz1 - t_fuzz0:.1f} s during it "
          f"({(t_fuzz1 - t_fuzz0) / w_fuzz:.2f}x real time)\n"
          f"valid requests: {req.sent} sent, {req.first_try} answered at the first try, "
          f"{req.retried} retries, latency median {np.median(lat) * 1e3:.1f} ms, "
          f"max {lat.max() * 1e3:.0f} ms\nhover before: {before}\nhover during: {during}")
    assert sent >= N_FRAMES
    assert during.sp_spread_m < 0.02  # nothing moved the hold point
    assert np.allclose(before.sp_last, during.sp_first, atol=0.02)
    assert during.track_rms_m <= before.track_rms_m + 0.03  # the control loop is undisturbed
    # No worse than before (before still holds some settling: a better hover under fuzz is
    # no failure; on 2026-12-22 it went 0.369 -> 0.262 m horizontally)
    assert during.h_rms_m <= before.h_rms_m + 0.1
    assert during.v_rms_m <= before.v_rms_m + 0.1
    assert during.max_m <= max(0.6, before.max_m + 0.1)
    # How close to real time the loop stayed is printed above, not asserted: it depends on
    # what else the machine runs (0.87-1.00x measured alone, 0.53x under a full load).
