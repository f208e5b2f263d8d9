#!/usr/bin/env python3
"""rovctl's daemon against pymavlink, the reference MAVLink implementation, acting as a ground station.

Starts `rovctl sim` and `rovctl run` (deadman mode, the default) on loopback. pymavlink then, as a ground
station on rovctl's operator endpoint and on the plant's link:
  - reads rovctl's HEARTBEAT (component 191, MAV_TYPE_ONBOARD_CONTROLLER, never the armed bit);
  - lists rovctl's parameters (PARAM_REQUEST_LIST), sets one and reads the echo, sees an out-of-range
    set refused (the old value echoed);
  - arms the plant, sends SET_POSITION_TARGET_LOCAL_NED and reads it back as POSITION_TARGET_LOCAL_NED;
  - sees an out-of-envelope setpoint refused by STATUSTEXT naming the limit, the target unchanged;
  - sends hold / release as COMMAND_LONG and reads the COMMAND_ACKs;
  - with a signing key (pymavlink's own MAVLink 2 signing): signed setpoints accepted, unsigned refused;
  - stops the daemon with SIGTERM: exit 0, SERVOn_FUNCTION back to Motor1..8.

Usage: test_daemon.py --rovctl target/release/rovctl
"""

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

MAV = mavutil.mavlink
ROVCTL = (1, 191)
POSITION_YAW_MASK = (
    MAV.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | MAV.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | MAV.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | MAV.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | MAV.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | MAV.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | MAV.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)
CONFIG = """
[link]
heartbeat_wait_s = 10.0
{signing}
[estimate]
surface_pressure_pa = 101325.0
water_density_kg_m3 = 1000.0
"""


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def check(cond, what):
    if not cond:
        raise AssertionError(what)
    print("ok:", what)


class Stack:
    """A plant and a daemon, with pymavlink connections to both."""

    def __init__(self, rovctl, workdir, key_hex=None):
        self.rovctl = rovctl
        self.dir = workdir
        self.sim = subprocess.Popen(
            [rovctl, "sim", "--listen", "udpin:127.0.0.1:0"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        line = self.sim.stdout.readline().strip()
        self.sim_port = int(line.rsplit(":", 1)[1])
        self.op_port = free_port()
        signing = ""
        if key_hex:
            key_file = os.path.join(workdir, "operator.key")
            with open(key_file, "w") as f:
                f.write(key_hex + "\n")
            signing = f'signing_key_file = "{key_file}"'
        self.config = os.path.join(workdir, "rovctl.toml")
        with open(self.config, "w") as f:
            f.write(CONFIG.format(signing=signing))
        self.state = os.path.join(workdir, "state.json")
        self.log = open(os.path.join(workdir, "rovctl.log"), "w")
        self.daemon = subprocess.Popen(
            [
                rovctl, "run", "--config", self.config,
                "--autopilot", f"udpout:127.0.0.1:{self.sim_port}",
                "--operator", f"udpin:127.0.0.1:{self.op_port}",
                "--state-file", self.state,
                "--telemetry-dir", os.path.join(workdir, "telemetry"),
            ],
            stderr=self.log,
        )
        # The ground station: QGroundControl's identity, on rovctl's operator endpoint.
        self.gcs = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{self.op_port}", source_system=255, source_component=190, dialect="ardupilotmega"
        )
        # The same ground station on the plant's link (as through a router).
        self.plant = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{self.sim_port}", source_system=255, source_component=190, dialect="ardupilotmega"
        )
        self.last_beat = 0.0

    def beat(self):
        if time.time() - self.last_beat > 0.5:
            self.last_beat = time.time()
            for c in (self.gcs, self.plant):
                c.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE)

    def recv(self, conn, types, timeout, cond=lambda m: True):
        """The first message of `types` from the wanted sender satisfying `cond`."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            self.beat()
            m = conn.recv_match(type=types, blocking=True, timeout=0.1)
            if m is None:
                continue
            if conn is self.gcs and (m.get_srcSystem(), m.get_srcComponent()) != ROVCTL:
                continue
            if cond(m):
                return m
        return None

    @staticmethod
    def drain(conn):
        """Forget what is buffered: every peer on a link sees every reply, so old ones would match."""
        while conn.recv_match(blocking=False) is not None:
            pass

    def texts(self, timeout, needle):
        m = self.recv(self.gcs, "STATUSTEXT", timeout, lambda m: needle in m.text)
        return m.text if m else None

    def setpoint(self, n, e, d, yaw=0.0):
        self.drain(self.gcs)
        self.gcs.mav.set_position_target_local_ned_send(
            0, ROVCTL[0], ROVCTL[1], MAV.MAV_FRAME_LOCAL_NED, POSITION_YAW_MASK, n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0
        )

    def plant_param(self, name):
        for _ in range(5):
            self.drain(self.plant)
            self.plant.mav.param_request_read_send(1, 1, name.encode(), -1)
            m = self.recv(self.plant, "PARAM_VALUE", 0.5, lambda m: m.param_id == name)
            if m:
                return m.param_value
        return None

    def arm(self):
        for _ in range(5):
            self.plant.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            if self.recv(self.plant, "COMMAND_ACK", 0.5, lambda m: m.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM):
                break
        hb = self.recv(
            self.plant, "HEARTBEAT", 3,
            lambda m: m.get_srcComponent() == 1 and m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED,
        )
        check(hb is not None, "plant armed")
        time.sleep(0.3)

    def wait_ready(self):
        """rovctl's heartbeat, and the deadman script seen alive (start-up logs it)."""
        deadline = time.time() + 60
        while time.time() < deadline:
            self.beat()
            with open(self.log.name) as f:
                if "deadman script alive" in f.read():
                    return
            if self.daemon.poll() is not None:
                break
            time.sleep(0.2)
        raise AssertionError("daemon not ready; log:\n" + open(self.log.name).read()[-3000:])

    def stop(self):
        for p in (self.daemon, self.sim):
            if p.poll() is None:
                p.kill()
                p.wait()
        self.log.close()


def main_phase(rovctl, workdir):
    s = Stack(rovctl, workdir)
    try:
        s.wait_ready()
        hb = s.recv(s.gcs, "HEARTBEAT", 5)
        check(hb is not None, "rovctl heartbeat on the operator endpoint")
        check(hb.get_srcComponent() == 191, "from component 191 (MAV_COMP_ID_ONBOARD_COMPUTER)")
        check(hb.type == MAV.MAV_TYPE_ONBOARD_CONTROLLER, "MAV_TYPE_ONBOARD_CONTROLLER")
        check(not hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED, "never claims to be armed")
        f1 = s.plant_param("SERVO1_FUNCTION")
        check(f1 == 94, f"SERVO1_FUNCTION = Script1 (deadman mode): {f1}")

        # rovctl's parameters, as a ground station's parameter editor reads them.
        s.drain(s.gcs)
        s.gcs.mav.param_request_list_send(*ROVCTL)
        params = {}
        count = None
        deadline = time.time() + 5
        while time.time() < deadline and (count is None or len(params) < count):
            m = s.recv(s.gcs, "PARAM_VALUE", 0.5)
            if m:
                params[m.param_id] = m.param_value
                count = m.param_count
        check(count is not None and len(params) == count, f"all {count} parameters listed")
        check(params.get("ROV_MAX_DEPTH") == 100.0, "ROV_MAX_DEPTH = 100 (the config's envelope)")
        check("PID_KP_Z" in params and params["PID_KP_Z"] > 0, "PID gains are parameters")
        s.drain(s.gcs)
        s.gcs.mav.param_set_send(ROVCTL[0], ROVCTL[1], b"ROV_MAX_DEPTH", 50.0, MAV.MAV_PARAM_TYPE_REAL32)
        m = s.recv(s.gcs, "PARAM_VALUE", 3, lambda m: m.param_id == "ROV_MAX_DEPTH")
        check(m is not None and m.param_value == 50.0, "PARAM_SET echoed with the new value")
        s.drain(s.gcs)
        s.gcs.mav.param_set_send(ROVCTL[0], ROVCTL[1], b"ROV_MAX_DEPTH", 5000.0, MAV.MAV_PARAM_TYPE_REAL32)
        m = s.recv(s.gcs, "PARAM_VALUE", 3, lambda m: m.param_id == "ROV_MAX_DEPTH")
        check(m is not None and m.param_value == 50.0, "out-of-range PARAM_SET refused, old value echoed")

        # A setpoint, read back.
        s.arm()
        s.setpoint(0.0, 0.0, 1.5, 0.0)
        t = s.recv(s.gcs, "POSITION_TARGET_LOCAL_NED", 5, lambda m: abs(m.z - 1.5) < 1e-3)
        check(t is not None, "POSITION_TARGET_LOCAL_NED echoes the setpoint (D 1.5 m)")
        check(t.coordinate_frame == MAV.MAV_FRAME_LOCAL_NED, "in MAV_FRAME_LOCAL_NED")
        check(s.texts(3, "engaged") is not None, "STATUSTEXT: engaged")

        # Outside the (now 50 m) envelope: refused, naming the limit; the target stays.
        s.setpoint(0.0, 0.0, 80.0, 0.0)
        text = s.texts(3, "refused")
        check(text is not None and "max_depth_m" in text, f"refused with the limit named: {text!r}")
        t = s.recv(s.gcs, "POSITION_TARGET_LOCAL_NED", 3)
        check(t is not None and abs(t.z - 1.5) < 1e-3, "active setpoint unchanged")

        # Commands: hold here, release.
        s.drain(s.gcs)
        s.gcs.mav.command_long_send(ROVCTL[0], ROVCTL[1], MAV.MAV_CMD_OVERRIDE_GOTO, 0, 0, 2, 0, 0, 0, 0, 0)
        ack = s.recv(s.gcs, "COMMAND_ACK", 3, lambda m: m.command == MAV.MAV_CMD_OVERRIDE_GOTO)
        check(ack is not None and ack.result == MAV.MAV_RESULT_ACCEPTED, "hold here: COMMAND_ACK accepted")
        s.gcs.mav.command_long_send(ROVCTL[0], ROVCTL[1], MAV.MAV_CMD_NAV_GUIDED_ENABLE, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = s.recv(s.gcs, "COMMAND_ACK", 3, lambda m: m.command == MAV.MAV_CMD_NAV_GUIDED_ENABLE)
        check(ack is not None and ack.result == MAV.MAV_RESULT_ACCEPTED, "release: COMMAND_ACK accepted")
        s.gcs.mav.command_long_send(ROVCTL[0], ROVCTL[1], MAV.MAV_CMD_USER_1, 0, 7, 0, 0, 0, 0, 0, 0)
        ack = s.recv(s.gcs, "COMMAND_ACK", 3, lambda m: m.command == MAV.MAV_CMD_USER_1)
        check(ack is not None and ack.result == MAV.MAV_RESULT_UNSUPPORTED, "unknown controller: UNSUPPORTED")
        nv = s.recv(s.gcs, "NAMED_VALUE_FLOAT", 3, lambda m: m.name == "loop_ms")
        check(nv is not None and 0 <= nv.value < 50, f"NAMED_VALUE_FLOAT loop_ms = {nv.value if nv else None}")

        # SIGTERM: clean exit, functions restored.
        s.daemon.send_signal(signal.SIGTERM)
        code = s.daemon.wait(timeout=20)
        check(code == 0, f"exit code after SIGTERM: {code}")
        check(s.plant_param("SERVO1_FUNCTION") == 33, "SERVO1_FUNCTION back to Motor1")
        check(not os.path.exists(s.state), "state file removed")
    finally:
        s.stop()


def signing_phase(rovctl, workdir):
    key = bytes(range(32))
    s = Stack(rovctl, workdir, key_hex=key.hex())
    try:
        s.wait_ready()
        s.arm()
        s.setpoint(0.0, 0.0, 1.0, 0.0)
        text = s.texts(3, "refused")
        check(text is not None and "unsigned" in text, f"unsigned setpoint refused: {text!r}")
        s.gcs.setup_signing(key, sign_outgoing=True)
        s.setpoint(0.0, 0.0, 1.0, 0.0)
        text = s.texts(3, "accepted")
        check(text is not None, f"pymavlink-signed setpoint accepted: {text!r}")
        # With signing set up and no allow_unsigned_callback, pymavlink drops unsigned or badly signed
        # frames: receiving rovctl's target at all means its replies carry valid signatures.
        t = s.recv(s.gcs, "POSITION_TARGET_LOCAL_NED", 3, lambda m: abs(m.z - 1.0) < 1e-3)
        check(t is not None, "signed setpoint active; rovctl's (signed) replies verified by pymavlink")
    finally:
        s.stop()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rovctl", required=True)
    args = ap.parse_args()
    rovctl = os.path.abspath(args.rovctl)
    workdir = tempfile.mkdtemp(prefix="rovctl-interop-daemon-")
    try:
        for phase, run in (("main", main_phase), ("signing", signing_phase)):
            os.makedirs(os.path.join(workdir, phase))
            run(rovctl, os.path.join(workdir, phase))
    except AssertionError as e:
        print("FAIL:", e, file=sys.stderr)
        for phase in ("main", "signing"):
            log = os.path.join(workdir, phase, "rovctl.log")
            if os.path.exists(log):
                print(f"--- {log}", file=sys.stderr)
                print(open(log).read()[-4000:], file=sys.stderr)
        return 1
    shutil.rmtree(workdir, ignore_errors=True)
    print("test_daemon.py: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
