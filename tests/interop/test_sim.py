#!/usr/bin/env python3
"""Interoperability test: pymavlink (the reference MAVLink implementation) against `rovctl sim`.

Starts `rovctl sim` on an ephemeral UDP port, connects with pymavlink as the GCS system id (255) and
the daemon's component id (191), and checks what a ground station relies on:

  heartbeat fields, default telemetry streams, a parameter set and read back, an unknown parameter
  getting no answer, arming (COMMAND_ACK and the heartbeat's armed bit), a message interval, and an
  RC_CHANNELS_OVERRIDE showing up in SERVO_OUTPUT_RAW on passthrough outputs.

Usage:  python tests/interop/test_sim.py --rovctl target/release/rovctl
Exit code 0 when every check passes, 1 otherwise (the failed check is printed).
"""

import argparse
import os
import subprocess
import sys
import time

# Speak MAVLink 2 from the first frame (the plant answers in MAVLink 2 either way).
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

GCS_SYSID = 255
DAEMON_COMPID = 191
SERVO_OUTPUT_RAW_ID = 36


class CheckFailed(Exception):
    pass


def check(condition, what):
    if not condition:
        raise CheckFailed(what)
    print(f"ok   {what}")


def start_plant(rovctl):
    proc = subprocess.Popen(
        [rovctl, "sim", "--listen", "udpin:127.0.0.1:0", "--log", "warn"],
        stdout=subprocess.PIPE,
        stderr=None,
        text=True,
    )
    line = proc.stdout.readline().strip()
    if not line.startswith("listening udpin:"):
        proc.kill()
        raise CheckFailed(f"rovctl sim did not start (first line: {line!r})")
    port = int(line.rsplit(":", 1)[1])
    return proc, port


def recv(conn, kind, timeout, where=None):
    deadline = time.time() + timeout
    while time.time() < deadline:
        msg = conn.recv_match(type=kind, blocking=True, timeout=max(0.0, deadline - time.time()))
        if msg is None:
            return None
        if where is None or where(msg):
            return msg
    return None


def param_set(conn, name, value):
    conn.mav.param_set_send(1, 1, name.encode(), float(value), mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    return recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == name)


def command(conn, cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = recv(conn, "COMMAND_ACK", 2.0, lambda m: m.command == cmd)
    return None if ack is None else ack.result


def servo8(m):
    return [getattr(m, f"servo{i}_raw") for i in range(1, 9)]


def run(port):
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}",
        source_system=GCS_SYSID,
        source_component=DAEMON_COMPID,
        dialect="ardupilotmega",
    )
    # A UDP server learns its peers from their first frame.
    conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    hb = conn.wait_heartbeat(timeout=5)
    check(hb is not None, "heartbeat received")
    check(hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1, "heartbeat from system 1 component 1")
    check(hb.type == mavutil.mavlink.MAV_TYPE_SUBMARINE, "MAV_TYPE_SUBMARINE")
    check(hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, "MAV_AUTOPILOT_ARDUPILOTMEGA")
    check(not hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, "disarmed at start")
    check(hb.custom_mode == 19, "MANUAL mode (19)")
    check(conn.mavlink20(), "MAVLink 2 on the wire")

    for kind in ("ATTITUDE", "SCALED_PRESSURE2", "SYS_STATUS", "GLOBAL_POSITION_INT", "SERVO_OUTPUT_RAW"):
        check(recv(conn, kind, 3.0) is not None, f"{kind} streamed by default")
    press = recv(conn, "SCALED_PRESSURE2", 3.0)
    check(1000.0 < press.press_abs < 1100.0, f"depth sensor at the surface reads {press.press_abs:.1f} hPa")
    status = recv(conn, "SYS_STATUS", 3.0)
    check(12000 < status.voltage_battery < 17000, f"battery {status.voltage_battery} mV")

    pv = param_set(conn, "SERVO1_FUNCTION", 51)
    check(pv is not None and pv.param_value == 51, "PARAM_SET SERVO1_FUNCTION = 51 answered")
    conn.mav.param_request_read_send(1, 1, b"SERVO1_FUNCTION", -1)
    pv = recv(conn, "PARAM_VALUE", 2.0, lambda m: m.param_id == "SERVO1_FUNCTION")
    check(pv is not None and pv.param_value == 51, "PARAM_REQUEST_READ reads it back")
    for n in range(2, 9):
        pv = param_set(conn, f"SERVO{n}_FUNCTION", 50 + n)
        check(pv is not None and pv.param_value == 50 + n, f"SERVO{n}_FUNCTION = RCIN{n}")
    conn.mav.param_request_read_send(1, 1, b"NO_SUCH_PARAM", -1)
    check(recv(conn, "PARAM_VALUE", 1.0) is None, "unknown parameter: no answer")

    result = command(conn, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, SERVO_OUTPUT_RAW_ID, 50000)
    check(result == mavutil.mavlink.MAV_RESULT_ACCEPTED, "SET_MESSAGE_INTERVAL accepted")

    result = command(conn, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    check(result == mavutil.mavlink.MAV_RESULT_ACCEPTED, "arm accepted")
    hb = recv(conn, "HEARTBEAT", 2.5, lambda m: m.get_srcComponent() == 1)
    check(hb is not None and hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED, "heartbeat says armed")

    pwm = [1600, 1610, 1620, 1630, 1640, 1650, 1660, 1670]
    conn.mav.rc_channels_override_send(1, 1, *pwm)
    sor = recv(conn, "SERVO_OUTPUT_RAW", 2.0, lambda m: servo8(m) == pwm)
    check(sor is not None, "override seen in SERVO_OUTPUT_RAW")

    # Count SERVO_OUTPUT_RAW for 2 s: 20 Hz asked for.
    start, n = time.time(), 0
    while time.time() - start < 2.0:
        if conn.recv_match(type="SERVO_OUTPUT_RAW", blocking=True, timeout=0.1) is not None:
            n += 1
    check(36 <= n <= 44, f"SERVO_OUTPUT_RAW at 20 Hz ({n} in 2 s)")

    conn.mav.rc_channels_override_send(1, 1, *([1500] * 8))
    result = command(conn, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    check(result == mavutil.mavlink.MAV_RESULT_ACCEPTED, "disarm accepted")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rovctl", default="target/release/rovctl", help="path to the rovctl binary")
    args = ap.parse_args()
    proc, port = start_plant(args.rovctl)
    try:
        run(port)
    except CheckFailed as e:
        print(f"FAIL {e}")
        return 1
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
    print("interop: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
