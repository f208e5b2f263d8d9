#!/usr/bin/env python3
"""A stand-in autopilot for testing hil_mav.py without ArduSub: just enough of ArduSub's MAVLink.

    fake_ardusub.py PORT [--swap A,B]

Listens on tcpin:127.0.0.1:PORT as system 1 component 1 and answers like ArduSub where hil_mav.py looks:
HEARTBEAT (armed bit), parameters (PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE), arm/disarm, and
SERVO_OUTPUT_RAW computed from the deadman rules (Script outputs follow overrides from GCS id / component
191 with a 250 ms hold while armed, else 1500). ATTITUDE and GLOBAL_POSITION_INT report a vehicle that
sits at 1.0 m depth, heading 90 deg. --swap A,B makes outputs A and B trade places in SERVO_OUTPUT_RAW (the
autopilot driving another output than the one commanded, e.g. Script functions on the wrong outputs).
"""

import argparse
import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

m = mavutil.mavlink


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("port", type=int)
    ap.add_argument("--swap", default="")
    args = ap.parse_args()
    swap = {}
    if args.swap:
        a, b = (int(x) for x in args.swap.split(","))
        swap = {a: b, b: a}

    params = {"SCR_ENABLE": 1.0, "MAV_GCS_SYSID": 255.0}
    for n in range(1, 9):
        params[f"SERVO{n}_FUNCTION"] = float(32 + n)
        params[f"SERVO{n}_TRIM"] = 1500.0
    armed = False
    holds = {}  # output -> (pwm, until)
    conn = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{args.port}", source_system=1, source_component=1)
    t_hb = t_servo = t_att = 0.0
    while True:
        now = time.time()
        if now - t_hb >= 1.0:
            base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            conn.mav.heartbeat_send(m.MAV_TYPE_SUBMARINE, m.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 19,
                                    m.MAV_STATE_ACTIVE if armed else m.MAV_STATE_STANDBY)
            t_hb = now
        if now - t_servo >= 0.05:
            out = []
            for n in range(1, 9):
                func = int(params[f"SERVO{n}_FUNCTION"])
                pwm = 1500
                if 94 <= func <= 101 and armed:
                    hold = holds.get(func - 93)
                    if hold and now < hold[1]:
                        pwm = hold[0]
                out.append(pwm)
            wired = [out[swap.get(n, n) - 1] for n in range(1, 9)]
            conn.mav.servo_output_raw_send(int(now * 1e6) & 0xFFFFFFFF, 0, *wired)
            t_servo = now
        if now - t_att >= 0.1:
            conn.mav.attitude_send(0, 0.0, 0.0, math.radians(90.0), 0.0, 0.0, 0.0)
            conn.mav.global_position_int_send(0, 0, 0, -1000, -1000, 0, 0, 0, 9000)
            t_att = now
        msg = conn.recv_match(blocking=True, timeout=0.01)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "PARAM_REQUEST_READ":
            name = msg.param_id
            if name in params:
                conn.mav.param_value_send(name.encode(), params[name], m.MAV_PARAM_TYPE_REAL32, len(params), 0)
        elif t == "PARAM_SET":
            name = msg.param_id
            if name in params:
                params[name] = msg.param_value
                conn.mav.param_value_send(name.encode(), params[name], m.MAV_PARAM_TYPE_REAL32, len(params), 0)
        elif t == "COMMAND_LONG" and msg.command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            armed = msg.param1 == 1
            conn.mav.command_ack_send(msg.command, m.MAV_RESULT_ACCEPTED)
        elif t == "RC_CHANNELS_OVERRIDE":
            if msg.get_srcSystem() == int(params["MAV_GCS_SYSID"]) and msg.get_srcComponent() == 191:
                for k in range(1, 9):
                    v = getattr(msg, f"chan{k}_raw")
                    if v not in (0, 65535):
                        holds[k] = (max(1100, min(1900, v)), time.time() + 0.25)


if __name__ == "__main__":
    main()
