#!/usr/bin/env python3
"""MAVLink side of the hil/ procedures, with pymavlink (the reference MAVLink implementation).

It watches and commands the autopilot on its OWN link (a second SITL port, or a second router endpoint),
never on rovctl's, so what it reports about depth, heading and outputs comes from ArduSub, not from rovctl.

    hil_mav.py --link ADDR snapshot FILE           save SERVO1..8_FUNCTION/_TRIM, SCR_ENABLE, GCS sysid
    hil_mav.py --link ADDR check-restored FILE     compare those parameters with a snapshot (exit 1 if not)
    hil_mav.py --link ADDR restore FILE            set the snapshot's SERVOn_* values back, confirm each one
    hil_mav.py --link ADDR arm | disarm            MANUAL mode + arm / disarm, wait for the heartbeat to agree
    hil_mav.py --link ADDR heading                 print the present heading (deg, 0..360)
    hil_mav.py --link ADDR wait-component COMPID TIMEOUT_S
    hil_mav.py --link ADDR wait-position TIMEOUT_S   wait for ArduSub's LOCAL_POSITION_NED (EKF horizontal
                                                   position); prints "X Y Z" (m, NED)
    hil_mav.py --link ADDR track DEPTH_M YAW_DEG --timeout S --settle S --depth-tol M --yaw-tol DEG
    hil_mav.py --link ADDR bench [--max-delta US] [--step US] [--hold S] [--outputs 1,2,...]

    hil_mav.py --link ADDR operator-heartbeat      (ADDR = rovctl's operator endpoint, e.g.
                                                   udpout:127.0.0.1:14600) a ground station's HEARTBEAT at
                                                   1 Hz until SIGTERM, so rovctl sees its operator present
    hil_mav.py --link ADDR operator-goto DEPTH_M YAW_DEG   (ADDR = rovctl's operator endpoint) a depth and
                                                   yaw only goto (x, y ignored by the type_mask); prints
                                                   rovctl's answer, exit 1 if refused

ADDR is in pymavlink's syntax: tcp:127.0.0.1:5762 (ArduSub SITL's SERIAL1), udpin:0.0.0.0:14551,
/dev/ttyACM0 (with --baud). Exit status: 0 ok, 1 check failed / target not reached, 2 usage or link error.

--wake ADDR (e.g. tcp:127.0.0.1:5760): ArduSub SITL opens SERIAL1/2 (5762/5763) only after a client has
connected to SERIAL0 (5760). When --link is a TCP address that refuses the connection and --wake is given,
this tool connects to the wake address once, waits for SITL's first HEARTBEAT there, disconnects (SERIAL0
accepts the next client, e.g. rovctl, afterwards) and tries --link again, for at most --connect-timeout s.
"""

import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("MAVLINK20", "1")
try:
    from pymavlink import mavutil
except ImportError:
    print("hil_mav.py: pymavlink is not installed (pip install pymavlink)", file=sys.stderr)
    sys.exit(2)

mavlink = mavutil.mavlink

# This tool's identity on the link: a system id of its own (not the GCS id, so ArduSub does not take it for
# the pilot) and component 195 (MAV_COMP_ID_PATHPLANNER, unused on a ROV), distinct from rovctl's 191.
TOOL_SYSID = 254
TOOL_COMPID = 195

ROVCTL_COMPID = 191  # rovctl's component id; the deadman script accepts overrides only from it
SCRIPT1_FUNCTION = 94
NEUTRAL_US = 1500
MANUAL_MODE = 19  # ArduSub custom_mode MANUAL
OUTPUTS = range(1, 9)

# Bench limits: the sweep never commands more than this away from neutral (props off, but a T200 at
# +-200 us already spins fast enough to hurt).
BENCH_HARD_LIMIT_US = 200


class LinkError(Exception):
    pass


def wake_sitl(addr, timeout=30.0):
    """Connect to SITL's SERIAL0 until its first HEARTBEAT (SITL starts then), then disconnect."""
    try:
        c = mavutil.mavlink_connection(addr, source_system=TOOL_SYSID, source_component=TOOL_COMPID,
                                       retries=1)
    except OSError as e:
        raise LinkError(f"nothing accepts on {addr} either ({e}): is SITL running?") from e
    try:
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout)
    finally:
        c.close()
    if hb is None:
        raise LinkError(f"connected to {addr} but no HEARTBEAT within {timeout:.0f} s")
    print(f"woke SITL through {addr} (first HEARTBEAT seen, disconnected)", file=sys.stderr)


def open_link(addr, baud, wake=None, timeout=30.0, source_system=TOOL_SYSID, source_component=TOOL_COMPID):
    """Open `addr`; a refused TCP connection is retried (after waking SITL through `wake`, once) until
    `timeout` s have passed."""
    if not addr.startswith("tcp:"):
        return mavutil.mavlink_connection(addr, baud=baud, source_system=source_system,
                                          source_component=source_component, autoreconnect=True)
    deadline = time.time() + timeout
    woken = False
    while True:
        try:
            return mavutil.mavlink_connection(addr, source_system=source_system,
                                              source_component=source_component, autoreconnect=True,
                                              retries=1)
        except OSError as e:
            if wake and not woken:
                print(f"{addr} refused ({e.strerror or e}): waking SITL through {wake}", file=sys.stderr)
                wake_sitl(wake)
                woken = True
            elif time.time() >= deadline:
                raise LinkError(f"{addr} refused the connection for {timeout:.0f} s ({e})") from e
            time.sleep(0.5)


def connect(addr, baud, wake=None, timeout=30.0):
    conn = open_link(addr, baud, wake, timeout)
    deadline = time.time() + 15
    # A SITL that has not started its clock may accept on SERIAL1/2 (it binds them at start-up) and
    # send nothing until a client connects to SERIAL0: wake it once if the link stays silent.
    wake_at = time.time() + 3 if wake and addr.startswith("tcp:") else None
    while time.time() < deadline:
        if wake_at is not None and time.time() >= wake_at:
            print(f"{addr} silent: waking SITL through {wake}", file=sys.stderr)
            try:
                wake_sitl(wake, timeout=10.0)
            except LinkError as e:
                print(f"not woken: {e}", file=sys.stderr)
            wake_at = None
            deadline = max(deadline, time.time() + 15)
        if addr.startswith("udpout:"):
            # A UDP server (a router endpoint, `rovctl sim`) answers only peers it has heard from.
            conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                    0, 0, mavlink.MAV_STATE_ACTIVE)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        if hb is not None and hb.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            conn.target_system = hb.get_srcSystem()
            conn.target_component = hb.get_srcComponent()
            return conn
    raise LinkError(f"no autopilot heartbeat on {addr} within 15 s")


def request_streams(conn, rate_hz=10):
    """Ask for the messages this tool reads, on this link (rates are per link in ArduPilot)."""
    interval_us = int(1e6 / rate_hz)
    for msg_id in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                   mavlink.MAVLINK_MSG_ID_VFR_HUD, mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW):
        conn.mav.command_long_send(conn.target_system, conn.target_component,
                                   mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us, 0, 0, 0, 0, 0)


def get_param(conn, name, timeout=3.0, retries=3):
    for _ in range(retries):
        conn.mav.param_request_read_send(conn.target_system, conn.target_component, name.encode(), -1)
        deadline = time.time() + timeout / retries
        while time.time() < deadline:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and m.param_id == name:
                return m.param_value
    return None


def set_param(conn, name, value, retries=4):
    """PARAM_SET and wait for the PARAM_VALUE that confirms it."""
    for _ in range(retries):
        conn.mav.param_set_send(conn.target_system, conn.target_component, name.encode(), float(value),
                                mavlink.MAV_PARAM_TYPE_REAL32)
        deadline = time.time() + 1.0
        while time.time() < deadline:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and m.param_id == name and abs(m.param_value - float(value)) < 1e-3:
                return True
    return False


def gcs_sysid(conn):
    v = get_param(conn, "MAV_GCS_SYSID")
    if v is None:
        v = get_param(conn, "SYSID_MYGCS")
    return None if v is None else int(round(v))


def servo_param_names():
    names = []
    for n in OUTPUTS:
        names += [f"SERVO{n}_FUNCTION", f"SERVO{n}_TRIM"]
    return names


def snapshot(conn):
    values = {}
    for name in servo_param_names() + ["SCR_ENABLE"]:
        v = get_param(conn, name)
        if v is None and name != "SCR_ENABLE":
            raise LinkError(f"could not read {name}")
        values[name] = v
    values["GCS_SYSID"] = gcs_sysid(conn)
    return values


def is_armed(conn, timeout=2.0):
    hb = None
    deadline = time.time() + timeout
    while time.time() < deadline:
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None and m.get_srcSystem() == conn.target_system and \
                m.get_srcComponent() == conn.target_component:
            hb = m
            break
    if hb is None:
        raise LinkError("no autopilot heartbeat")
    return bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def drain_statustext(conn, seconds):
    deadline = time.time() + seconds
    texts = []
    while time.time() < deadline:
        m = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if m is not None:
            texts.append(m.text)
    return texts


def arm(conn, want):
    if want:
        conn.mav.set_mode_send(conn.target_system, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MANUAL_MODE)
    conn.mav.command_long_send(conn.target_system, conn.target_component,
                               mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1 if want else 0, 0, 0, 0, 0, 0, 0)
    deadline = time.time() + 10
    while time.time() < deadline:
        if is_armed(conn) == want:
            return True
    texts = drain_statustext(conn, 1.0)
    for t in texts:
        print(f"  autopilot: {t}")
    return False


# -- reading the vehicle --------------------------------------------------------------------------------------

class Pose:
    """Depth (m, positive down) and heading (deg, 0..360) as ArduSub reports them."""

    def __init__(self):
        self.depth_m = None
        self.depth_source = None
        self.heading_deg = None
        self.servo_us = None

    def update(self, m):
        t = m.get_type()
        if t == "GLOBAL_POSITION_INT":
            # ArduSub's altitude is referenced to the water surface (home): relative_alt is -depth, in mm.
            self.depth_m = -m.relative_alt / 1000.0
            self.depth_source = "GLOBAL_POSITION_INT.relative_alt"
        elif t == "VFR_HUD" and self.depth_source != "GLOBAL_POSITION_INT.relative_alt":
            self.depth_m = -m.alt
            self.depth_source = "VFR_HUD.alt"
        elif t == "ATTITUDE":
            self.heading_deg = math.degrees(m.yaw) % 360.0
        elif t == "SERVO_OUTPUT_RAW":
            self.servo_us = [getattr(m, f"servo{n}_raw") for n in OUTPUTS]


def read_pose(conn, pose, seconds):
    deadline = time.time() + seconds
    while time.time() < deadline:
        m = conn.recv_match(type=["GLOBAL_POSITION_INT", "VFR_HUD", "ATTITUDE", "SERVO_OUTPUT_RAW"],
                            blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == conn.target_system:
            pose.update(m)


def wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


# -- commands -------------------------------------------------------------------------------------------------

def cmd_snapshot(conn, args):
    values = snapshot(conn)
    with open(args.file, "w", encoding="utf-8") as f:
        json.dump(values, f, indent=1, sort_keys=True)
    funcs = ",".join(str(int(values[f"SERVO{n}_FUNCTION"])) for n in OUTPUTS)
    print(f"saved to {args.file}: SERVO1..8_FUNCTION = {funcs}, SCR_ENABLE = {values['SCR_ENABLE']}, "
          f"GCS sysid = {values['GCS_SYSID']}")
    return 0


def load_snapshot(path):
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def cmd_check_restored(conn, args):
    saved = load_snapshot(args.file)
    bad = []
    for name in servo_param_names():
        now = get_param(conn, name)
        if now is None or abs(now - saved[name]) > 1e-3:
            bad.append(f"{name} = {now}, was {saved[name]}")
    pose = Pose()
    request_streams(conn)
    read_pose(conn, pose, 1.5)
    if pose.servo_us is not None:
        print("SERVO_OUTPUT_RAW 1..8: " + " ".join(str(v) for v in pose.servo_us))
    if bad:
        for b in bad:
            print("NOT RESTORED: " + b)
        return 1
    print("parameters restored: SERVO1..8_FUNCTION/_TRIM as before")
    return 0


def cmd_restore(conn, args):
    saved = load_snapshot(args.file)
    failed = []
    for name in servo_param_names():
        now = get_param(conn, name)
        if now is not None and abs(now - saved[name]) < 1e-3:
            continue
        if not set_param(conn, name, saved[name]):
            failed.append(name)
    if failed:
        print("could not confirm: " + ", ".join(failed))
        return 1
    print(f"restored SERVO1..8_FUNCTION/_TRIM from {args.file}")
    return 0


def cmd_arm(conn, args):
    ok = arm(conn, args.command == "arm")
    print(f"{args.command}: {'ok' if ok else 'FAILED'}")
    return 0 if ok else 1


def cmd_heading(conn, args):
    pose = Pose()
    request_streams(conn)
    read_pose(conn, pose, 1.5)
    if pose.heading_deg is None:
        print("no ATTITUDE received", file=sys.stderr)
        return 1
    print(f"{pose.heading_deg:.1f}")
    return 0


def cmd_wait_component(conn, args):
    deadline = time.time() + args.timeout_s
    while time.time() < deadline:
        m = conn.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.5)
        if m is None or m.get_srcComponent() != args.compid:
            continue
        if m.get_type() == "HEARTBEAT":
            print(f"heartbeat from {m.get_srcSystem()}/{m.get_srcComponent()}")
            return 0
    print(f"no heartbeat from component {args.compid} within {args.timeout_s} s", file=sys.stderr)
    return 1


def wait_local_position(conn, timeout_s):
    """Wait for LOCAL_POSITION_NED (ArduSub sends it only once its EKF has a horizontal position: on a fresh
    SITL about 40 s after start, when "EKF3 IMU0 is using GPS"). Returns the message or None."""
    interval_us = 100000
    deadline = time.time() + timeout_s
    next_request = 0.0
    while time.time() < deadline:
        if time.time() >= next_request:
            conn.mav.command_long_send(conn.target_system, conn.target_component,
                                       mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                       mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, interval_us, 0, 0, 0, 0, 0)
            next_request = time.time() + 5.0
        m = conn.recv_match(type=["LOCAL_POSITION_NED", "STATUSTEXT"], blocking=True, timeout=0.5)
        if m is None or m.get_srcSystem() != conn.target_system:
            continue
        if m.get_type() == "STATUSTEXT":
            if "EKF" in m.text or "GPS" in m.text:
                print(f"  autopilot: {m.text}", file=sys.stderr)
            continue
        return m
    return None


def cmd_wait_position(conn, args):
    start = time.time()
    m = wait_local_position(conn, args.timeout_s)
    if m is None:
        print(f"no LOCAL_POSITION_NED within {args.timeout_s:.0f} s: the autopilot has no horizontal "
              f"position (SITL: EKF not using GPS yet)", file=sys.stderr)
        return 1
    print(f"LOCAL_POSITION_NED after {time.time() - start:.1f} s", file=sys.stderr)
    print(f"{m.x:.2f} {m.y:.2f} {m.z:.2f}")
    return 0


# -- acting as the operator / ground station on rovctl's operator endpoint -------------------------------------

OPERATOR_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER: a ground station
VEHICLE_SYSID = 1      # rovctl's system id (link.system_id)

# SET_POSITION_TARGET_LOCAL_NED type_mask: velocity, acceleration and yaw rate ignored (position + yaw).
TYPEMASK_POS_YAW = 0x09F8
TYPEMASK_X_Y_IGNORE = 0x0003


def open_operator(addr):
    return mavutil.mavlink_connection(addr, source_system=255, source_component=OPERATOR_COMPID)


def gcs_heartbeat(conn):
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                            mavlink.MAV_STATE_ACTIVE)


def send_goto(conn, x, y, z, yaw_rad, type_mask=TYPEMASK_POS_YAW, target=(VEHICLE_SYSID, ROVCTL_COMPID)):
    conn.mav.set_position_target_local_ned_send(0, target[0], target[1], mavlink.MAV_FRAME_LOCAL_NED,
                                                type_mask, x, y, z, 0, 0, 0, 0, 0, 0, yaw_rad, 0)


def rovctl_answer(conn, timeout_s):
    """rovctl's STATUSTEXT answer to a setpoint ('rovctl: accepted goto ...' / 'rovctl: refused goto: ...')."""
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        m = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if m is not None and m.get_srcComponent() == ROVCTL_COMPID and \
                ("accepted" in m.text or "refused" in m.text):
            return m.text
    return None


def cmd_operator_heartbeat(addr):
    import signal
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    conn = open_operator(addr)
    try:
        while True:
            gcs_heartbeat(conn)
            # Drain whatever rovctl sends back so the socket buffer never fills.
            deadline = time.time() + 1.0
            while time.time() < deadline:
                conn.recv_match(blocking=True, timeout=0.2)
    except KeyboardInterrupt:
        return 0


def cmd_operator_goto(addr, args):
    conn = open_operator(addr)
    yaw = math.radians(wrap_deg(args.yaw_deg))
    for attempt in range(3):
        gcs_heartbeat(conn)
        send_goto(conn, 0, 0, args.depth_m, yaw, TYPEMASK_POS_YAW | TYPEMASK_X_Y_IGNORE)
        text = rovctl_answer(conn, 2.0)
        if text is not None:
            print(text)
            return 0 if "accepted" in text else 1
    print("no answer from rovctl to the goto (3 tries)", file=sys.stderr)
    return 1


def cmd_track(conn, args):
    """Report depth and heading error until both stay inside tolerance for --settle seconds."""
    pose = Pose()
    request_streams(conn)
    start = time.time()
    inside_since = None
    last_print = 0.0
    while True:
        read_pose(conn, pose, 0.2)
        now = time.time()
        if pose.depth_m is None or pose.heading_deg is None:
            if now - start > 10:
                print("no depth or attitude from the autopilot", file=sys.stderr)
                return 1
            continue
        dz = pose.depth_m - args.depth_m
        dpsi = wrap_deg(pose.heading_deg - args.yaw_deg)
        inside = abs(dz) <= args.depth_tol and abs(dpsi) <= args.yaw_tol
        inside_since = (inside_since or now) if inside else None
        if now - last_print >= 2.0:
            print(f"t={now - start:5.1f}s depth {pose.depth_m:6.2f} m (error {dz:+.2f}), "
                  f"heading {pose.heading_deg:6.1f} deg (error {dpsi:+.1f})"
                  + ("  inside" if inside else ""))
            last_print = now
        if inside_since is not None and now - inside_since >= args.settle:
            print(f"REACHED: depth error {dz:+.3f} m, heading error {dpsi:+.2f} deg "
                  f"(held {args.settle:.0f} s; depth from {pose.depth_source})")
            return 0
        if now - start > args.timeout:
            print(f"NOT REACHED in {args.timeout:.0f} s: depth error {dz:+.3f} m "
                  f"(tolerance {args.depth_tol}), heading error {dpsi:+.2f} deg (tolerance {args.yaw_tol})")
            return 1


# -- bench sweep ----------------------------------------------------------------------------------------------

def ask(prompt):
    try:
        return input(prompt).strip()
    except EOFError:
        return "q"


def send_override(conn, gcs_id, pwm_by_channel):
    """RC_CHANNELS_OVERRIDE as rovctl sends it: from the GCS system id and rovctl's component id, so the
    deadman script applies it; 65535 = ignore on channels without a value."""
    chans = [pwm_by_channel.get(n, 65535) for n in OUTPUTS]
    src_sys, src_comp = conn.mav.srcSystem, conn.mav.srcComponent
    conn.mav.srcSystem, conn.mav.srcComponent = gcs_id, ROVCTL_COMPID
    try:
        conn.mav.rc_channels_override_send(conn.target_system, conn.target_component, *chans)
    finally:
        conn.mav.srcSystem, conn.mav.srcComponent = src_sys, src_comp


def hold_and_check(conn, gcs_id, pose, pwm_by_channel, seconds):
    """Send the override at 20 Hz for `seconds`; return the SERVO_OUTPUT_RAW seen at the end."""
    deadline = time.time() + seconds
    while time.time() < deadline:
        send_override(conn, gcs_id, pwm_by_channel)
        read_pose(conn, pose, 0.05)
    return pose.servo_us


def cmd_bench(conn, args):
    """Props-off sweep: outputs to Script1..8, armed, one thruster at a time in small steps."""
    if args.max_delta > BENCH_HARD_LIMIT_US or args.max_delta <= 0:
        print(f"--max-delta must be in 1..{BENCH_HARD_LIMIT_US} us", file=sys.stderr)
        return 2
    outputs = [int(x) for x in args.outputs.split(",")]
    if any(o not in OUTPUTS for o in outputs):
        print("--outputs: numbers 1..8", file=sys.stderr)
        return 2
    gcs_id = gcs_sysid(conn)
    if gcs_id is None:
        print("cannot read MAV_GCS_SYSID or SYSID_MYGCS", file=sys.stderr)
        return 2
    if get_param(conn, "SCR_ENABLE") != 1:
        print("SCR_ENABLE is not 1: install and enable the deadman script first (hil/README.md, "
              "procedure 3)", file=sys.stderr)
        return 2

    saved = snapshot(conn)
    with open(args.state, "w", encoding="utf-8") as f:
        json.dump(saved, f, indent=1, sort_keys=True)
    print(f"saved SERVO1..8 parameters to {args.state} (restore by hand: hil_mav.py --link ... restore "
          f"{args.state})")
    pose = Pose()
    request_streams(conn, rate_hz=20)
    results = []
    code = 1
    try:
        for n in OUTPUTS:
            if not set_param(conn, f"SERVO{n}_TRIM", NEUTRAL_US) or \
                    not set_param(conn, f"SERVO{n}_FUNCTION", SCRIPT1_FUNCTION + n - 1):
                raise LinkError(f"SERVO{n} parameters not confirmed")
        read_pose(conn, pose, 2.0)  # the script re-reads the output map every 0.5 s
        if pose.servo_us is None or any(abs(v - NEUTRAL_US) > 2 for v in pose.servo_us):
            raise LinkError(f"outputs not at {NEUTRAL_US} with Script functions (SERVO_OUTPUT_RAW "
                            f"{pose.servo_us}): is the deadman script running?")
        print("all eight outputs at 1500 with Script1..8: the deadman script is running")
        if ask("Arm the vehicle for the sweep? Type 'arm': ") != "arm":
            print("not armed: stopping")
            return 1
        if not arm(conn, True):
            raise LinkError("arming failed")
        steps = []
        s = args.step
        while s <= args.max_delta:
            steps.append(s)
            s += args.step
        for n in outputs:
            answer = ask(f"\nThruster on output {n}: Enter = sweep it, s = skip, q = stop: ")
            if answer == "q":
                break
            if answer == "s":
                continue
            seen_ok = True
            for delta in steps + [-d for d in steps]:
                pwm = NEUTRAL_US + delta
                cmd = {k: NEUTRAL_US for k in OUTPUTS}
                cmd[n] = pwm
                servo = hold_and_check(conn, gcs_id, pose, cmd, args.hold)
                ok = servo is not None and abs(servo[n - 1] - pwm) <= 2 and \
                    all(abs(servo[k - 1] - NEUTRAL_US) <= 2 for k in OUTPUTS if k != n)
                print(f"  output {n} at {pwm} us: SERVO_OUTPUT_RAW {servo} {'ok' if ok else 'MISMATCH'}")
                seen_ok &= ok
                hold_and_check(conn, gcs_id, pose, {k: NEUTRAL_US for k in OUTPUTS}, 0.5)
                if not ok:
                    break
            moved = ask("  Which thruster turned (number on the frame, 0 = none)? ")
            direction = ask("  Direction right for + and - (as configured in thrusters.toml)? [y/n] ")
            results.append((n, seen_ok, moved, direction))
        code = 0 if results and all(ok and moved == str(n) and d == "y" for n, ok, moved, d in results) else 1
    except (LinkError, KeyboardInterrupt) as e:
        print(f"\nstopping: {e}")
        code = 1
    finally:
        # Stop sending: the deadman script returns every output to neutral within 0.25 s by itself.
        time.sleep(0.5)
        arm(conn, False)
        restore_ok = True
        for name in servo_param_names():
            if not set_param(conn, name, saved[name]):
                restore_ok = False
                print(f"could not confirm {name} = {saved[name]}: restore with "
                      f"hil_mav.py --link ... restore {args.state}")
        if restore_ok:
            print("SERVO1..8 parameters restored")
        else:
            code = 1
    print("\nsummary (output, SERVO_OUTPUT_RAW ok, thruster that turned, direction ok):")
    for r in results:
        print(f"  {r[0]}: {'ok' if r[1] else 'MISMATCH'}, {r[2]}, {r[3]}")
    return code


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--link", required=True, help="the autopilot link, pymavlink syntax")
    ap.add_argument("--baud", type=int, default=115200)
    ap.add_argument("--wake", metavar="ADDR", help="SITL's SERIAL0 (tcp:127.0.0.1:5760), connected to once "
                    "if --link refuses (SITL opens 5762/5763 only after a client connected to 5760)")
    ap.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                    help="how long a refused TCP --link is retried")
    sub = ap.add_subparsers(dest="command", required=True)
    for name in ("snapshot", "check-restored", "restore"):
        p = sub.add_parser(name)
        p.add_argument("file")
    sub.add_parser("arm")
    sub.add_parser("disarm")
    sub.add_parser("heading")
    p = sub.add_parser("wait-component")
    p.add_argument("compid", type=int)
    p.add_argument("timeout_s", type=float)
    p = sub.add_parser("wait-position")
    p.add_argument("timeout_s", type=float)
    sub.add_parser("operator-heartbeat")
    p = sub.add_parser("operator-goto")
    p.add_argument("depth_m", type=float)
    p.add_argument("yaw_deg", type=float)
    p = sub.add_parser("track")
    p.add_argument("depth_m", type=float)
    p.add_argument("yaw_deg", type=float)
    p.add_argument("--timeout", type=float, default=90.0)
    p.add_argument("--settle", type=float, default=5.0)
    p.add_argument("--depth-tol", type=float, default=0.15)
    p.add_argument("--yaw-tol", type=float, default=5.0)
    p = sub.add_parser("bench")
    p.add_argument("--max-delta", type=int, default=100, help="largest |PWM - 1500| in the sweep (us)")
    p.add_argument("--step", type=int, default=25, help="PWM step (us)")
    p.add_argument("--hold", type=float, default=1.5, help="seconds at each step")
    p.add_argument("--outputs", default="1,2,3,4,5,6,7,8")
    p.add_argument("--state", default="rovctl-bench-params.json")
    args = ap.parse_args()

    handlers = {
        "snapshot": cmd_snapshot, "check-restored": cmd_check_restored, "restore": cmd_restore,
        "arm": cmd_arm, "disarm": cmd_arm, "heading": cmd_heading, "wait-component": cmd_wait_component,
        "track": cmd_track, "bench": cmd_bench, "wait-position": cmd_wait_position,
    }
    # These two talk to rovctl's operator endpoint, not to the autopilot.
    if args.command == "operator-heartbeat":
        return cmd_operator_heartbeat(args.link)
    if args.command == "operator-goto":
        return cmd_operator_goto(args.link, args)
    try:
        conn = connect(args.link, args.baud, args.wake, args.connect_timeout)
        return handlers[args.command](conn, args)
    except LinkError as e:
        print(f"hil_mav.py: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
