"""The MAVLink endpoint's cost per received datagram, in process, for a hostile mix and for
plain ground-station traffic.

An :class:`~autopilot.vehicle.Autopilot` (no simulator: no estimate yet) with the endpoint,
missions and offboard enabled; datagrams are sent to its ground-station socket over loopback
in bursts of 200 and one ``poll`` handles each burst (the per-poll time budget lifted, so the
figure is the cost, not the budget). Reported: microseconds per datagram, including the
answers the endpoint sends.

    .venv/bin/python -m bench.bench_mavlink_endpoint [--datagrams 20000] [--seed 1]
"""
from __future__ import annotations

import argparse
import random
import socket
import struct
import sys
import time

from pymavlink.dialects.v20 import common as mav

import autopilot.mavlink.endpoint as endpoint_module
from autopilot.control.airframes import airframe_params
from autopilot.params import ParamStore
from autopilot.vehicle import Autopilot


def hostile(rng: random.Random, enc) -> bytes:
    """Random bytes, fake headers, truncated and corrupted frames, random message ids with
    random payloads and good CRCs, commands and parameter sets with NaN/Inf."""
    k = rng.randrange(6)
    good = enc.command_long_encode(1, 1, rng.randrange(65536), 0,
                                   *(rng.choice((float("nan"), float("inf"), 1.0))
                                     for _ in range(7))).pack(enc)
    if k == 0:
        return rng.randbytes(rng.randint(1, 280))
    if k == 1:
        return bytes([0xFD, rng.randrange(256), 0]) + rng.randbytes(rng.randint(0, 40))
    if k == 2:
        return good[:rng.randint(1, len(good) - 1)]
    if k == 3:
        bad = bytearray(good)
        bad[rng.randrange(len(bad))] ^= 0x10
        return bytes(bad)
    if k == 4:
        msg_id = rng.choice(sorted(mav.mavlink_map))
        cls = mav.mavlink_map[msg_id]
        payload = rng.randbytes(rng.randint(1, cls.unpacker.size))
        hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, rng.randrange(256), 1,
                          msg_id & 0xFFFF, msg_id >> 16)
        crc = mav.x25crc(hdr[1:] + payload)
        crc.accumulate(bytes([cls.crc_extra]))
        return hdr + payload + struct.pack("<H", crc.crc)
    return enc.param_set_encode(1, 1, b"MPC_XY_P", float("nan"), 9).pack(enc)


def plain(rng: random.Random, enc) -> bytes:
    """What a ground station sends: heartbeats, pings, parameter reads, mission list."""
    k = rng.randrange(4)
    if k == 0:
        return enc.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(enc)
    if k == 1:
        return enc.ping_encode(1, 2, 0, 0).pack(enc)
    if k == 2:
        return enc.param_request_read_encode(1, 1, b"MPC_XY_P", -1).pack(enc)
    return enc.mission_request_list_encode(1, 1, 0).pack(enc)


def measure(make, n: int, seed: int) -> float:
    endpoint_module.RECEIVE_BUDGET_S = 10.0
    ap = Autopilot(ParamStore(airframe_params("racer5")))
    ap.set_origin(47.397742, 8.545594, 488.0)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    port = sink.getsockname()[1]
    ep = endpoint_module.MavlinkEndpoint(ap, "127.0.0.1", (port, port), (0, 0))
    ep.enable_missions()
    ep.enable_offboard()
    addr = ("127.0.0.1", ep.links[1].sock.getsockname()[1])
    rng = random.Random(seed)
    enc = mav.MAVLink(None, srcSystem=77, srcComponent=1)
    data = [make(rng, enc) for _ in range(n)]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spent = 0.0
    try:
        for i in range(0, n, 200):
            for d in data[i:i + 200]:
                tx.sendto(d, addr)
            t0 = time.perf_counter()
            ep.poll(time.monotonic(), time.time())
            spent += time.perf_counter() - t0
            try:
                while True:
                    sink.recvfrom(65535)
            except BlockingIOError:
                pass
    finally:
        ep.close()
        tx.close()
        sink.close()
    return spent / n * 1e6


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--datagrams", type=int, default=20000)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    for name, make in (("hostile mix", hostile), ("ground-station traffic", plain)):
        us = measure(make, args.datagrams, args.seed)
        print(f"{name}: {us:.1f} us per datagram ({1e6 / us:,.0f} datagrams/s of one core)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
