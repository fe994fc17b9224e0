"""A simulated autopilot for the daemon tests, run as its own process (``python fake_autopilot.py ...``).

On one UDP socket (the port the bridge's ``udpout`` link points at) it behaves as PX4 does towards a
companion component: HEARTBEAT as MAV_AUTOPILOT_PX4 / quadrotor from component 1 of system 1 (1 Hz) and its
own ATTITUDE (roll ``--roll`` rad, 20 Hz), both to the bridge and to a ground station's port; it answers
TIMESYNC requests with its own clock (CLOCK_MONOTONIC + ``--clock-offset-s``, in ns) and sends its own
requests to the bridge (2 Hz), from whose answers it measures the bridge's offset error:

    error = tc1 − (ts1 + now) / 2        (the bridge's idea of our clock, at the middle of the round trip)

It also notes every ODOMETRY received (``time_usec`` and its arrival on our clock). On SIGTERM it prints one
JSON line: the offset errors with their round trips, and the ODOMETRY list.
"""
from __future__ import annotations

import argparse
import json
import signal
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

import mavlink_defs  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port-file", required=True, help="write the bound UDP port here")
    ap.add_argument("--gcs-port", type=int, required=True)
    ap.add_argument("--clock-offset-s", type=float, default=5000.0)
    ap.add_argument("--roll", type=float, default=0.5)
    args = ap.parse_args()
    d = mavlink_defs.load()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.01)
    Path(args.port_file).write_text(str(sock.getsockname()[1]))
    gcs = ("127.0.0.1", args.gcs_port)
    bridge_addr = None

    class Out:
        def write(self, buf):
            for dest in (bridge_addr, gcs):
                if dest is not None:
                    try:
                        sock.sendto(bytes(buf), dest)
                    except OSError:
                        pass

    mav = d.MAVLink(Out(), srcSystem=1, srcComponent=1)
    parser = d.MAVLink(None)
    parser.robust_parsing = True
    offset_ns = int(args.clock_offset_s * 1e9)

    def now_ns() -> int:
        return time.monotonic_ns() + offset_ns

    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    errors, odometry = [], []
    next_beat = next_att = next_sync = 0.0
    boot = time.monotonic()
    while not stop:
        t = time.monotonic()
        if t >= next_beat:
            next_beat = t + 1.0
            mav.send(d.MAVLink_heartbeat_message(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_PX4, 0, 0,
                                                 d.MAV_STATE_STANDBY, 3))
        if t >= next_att:
            next_att = t + 0.05
            mav.send(d.MAVLink_attitude_message(int((t - boot) * 1000), args.roll, -0.1, 1.0, 0.0, 0.0, 0.0))
        if t >= next_sync and bridge_addr is not None:
            next_sync = t + 0.5
            mav.send(d.MAVLink_timesync_message(0, now_ns(), 0, 0))
        try:
            data, addr = sock.recvfrom(65535)
        except socket.timeout:
            continue
        except OSError:
            continue
        arrival = now_ns()
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            continue
        # the bridge is the sender of system 1's other components (the vehicle's): MAVSDK, listening on the
        # ground station's port, answers us too, and taking its address would send our heartbeats away from the
        # bridge (which then, 5 s on, says the autopilot fell silent)
        if any(m.get_srcSystem() == 1 and m.get_srcComponent() != 1 for m in msgs):
            bridge_addr = addr
        for m in msgs:
            kind = m.get_type()
            if kind == "TIMESYNC":
                if m.tc1 == 0:  # a request from the bridge: our clock
                    mav.send(d.MAVLink_timesync_message(now_ns(), m.ts1, m.get_srcSystem(), m.get_srcComponent()))
                elif (m.target_system, m.target_component) == (1, 1):
                    back = now_ns()
                    errors.append({"t_s": time.monotonic() - boot, "error_ns": m.tc1 - (m.ts1 + back) / 2,
                                   "rtt_ns": back - m.ts1})
            elif kind == "ODOMETRY":
                odometry.append({"time_usec": m.time_usec, "arrival_ns": arrival})
    print(json.dumps({"timesync": errors, "odometry": odometry, "offset_ns": offset_ns}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
