#!/usr/bin/env python3
"""SITL bench: rovctl's PID and MPC, and ArduSub's own GUIDED mode as the reference, on ArduSub SITL.

    hil/sitl_bench.py [--only pid,mpc,guided] [--json FILE] [--hold S] [--window S] [--step-hold S]
                      [--depth M] [--step-depth M] [--step-yaw DEG] [--autopilot ADDR] [--monitor ADDR]
                      [--gcs ADDR] [--config FILE] [--rovctl PATH] [--out DIR]
    hil/sitl_bench.py --replay TLOG [--hold S] [--window S]     the station-keeping figures of a recording

For each run (in the order pid, mpc, guided; --only picks some):
  pid, mpc   starts `rovctl run` itself (config = --config with [control] controller set to the run's
             controller; state file and telemetry in a temporary directory), keeps a ground-station heartbeat
             on rovctl's operator endpoint, arms in MANUAL, sends a goto to the present N, E at --depth and
             the present heading, holds --hold s, then steps --step-depth m deeper and --step-yaw degrees
             and holds --step-hold s; releases, disarms, stops rovctl with SIGTERM and checks that
             SERVO1..8_FUNCTION/_TRIM are back as they were.
  guided     no rovctl: this script is the ground station (HEARTBEAT and MANUAL_CONTROL at rest, x = y = r =
             0, z = 500, from system id 255 at 5 Hz on --gcs), arms, sets GUIDED and sends
             SET_POSITION_TARGET_LOCAL_NED position + yaw at 2 Hz, same targets and times.
Between runs the vehicle is brought back to the surface (SURFACE mode), so each rovctl start calibrates its
surface pressure at the surface.

Everything is judged from ArduSub's own telemetry on --monitor (LOCAL_POSITION_NED, ATTITUDE,
SERVO_OUTPUT_RAW requested at 10 Hz on that link), stamped with the autopilot's boot clock:
  station keeping, the last --window s of the hold: depth RMS / max |error| (LOCAL_POSITION_NED z against
  the commanded depth; for rovctl's runs z is moved into rovctl's depth frame, whose zero is its p0, by
  the mean difference of ArduSub's barometer depth and z: frame_offset()), horizontal RMS (distance from the commanded N, E), yaw RMS (ATTITUDE);
  PWM variation per thruster = sum over outputs 1..8 of sum |dPWM| / window / 8 (us/s);
  thrust-sign reversals per thruster = changes of sign(PWM - 1500) with a +-25 us dead band (from > +25 to
  < -25 or back), summed over outputs 1..8, / window / 8 (1/s);
  the step (whole --step-hold window): 2 % settling time (last time the error was outside 2 % of the step;
  "-" = not settled in the window) and overshoot (% of the step) for depth and yaw, PWM variation.

Exit status: 0 done (or skipped: SITL not running), 1 a run failed (rovctl refused / crashed / parameters not
restored), 2 set-up problem. Needs pymavlink; the rovctl binary defaults to target/release/rovctl.
"""

import argparse
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import hil_mav as hm  # noqa: E402  (sets MAVLINK20, imports pymavlink or exits 2)

mavutil = hm.mavutil
mavlink = hm.mavlink

HERE = os.path.dirname(os.path.abspath(__file__))
RUNS = ("pid", "mpc", "guided")
GUIDED_MODE = 4
SURFACE_MODE = 9
ALT_HOLD_MODE = 2
DEAD_BAND_US = 25
OUTPUTS = 8

# The ArduSub SITL reference note's figures (measured 2026-12-17 on a separate link, rovctl as landed
# 2026-12-13): a sanity check, printed under the table.
BASELINE = {
    "pid": {"depth_rms_m": 0.143, "horiz_rms_m": 0.071, "yaw_rms_deg": 0.33, "pwm_var_us_s": 434,
            "reversals_s": 5.5},
    "mpc": {"depth_rms_m": 0.097, "horiz_rms_m": 0.134, "yaw_rms_deg": 2.0, "pwm_var_us_s": 3044,
            "reversals_s": 8.1},
    "guided": {"depth_rms_m": 0.004, "horiz_rms_m": 0.057, "yaw_rms_deg": 0.2, "pwm_var_us_s": 4.6,
               "reversals_s": 0.0},
}


class BenchError(Exception):
    pass


def wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


# -- the monitor link: ArduSub's telemetry, stamped with its boot clock -----------------------------------------

class Recorder:
    """Reads the monitor link (and drains any other link given as a ticker) and keeps ArduSub's samples:
    lpos (t, x, y, z), att (t, roll, pitch, yaw), servo (t, [pwm1..8]), t in s of the autopilot's boot clock."""

    STREAMS = (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE,
               mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
               mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE, mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE2)

    def __init__(self, conn, rate_hz=10.0):
        self.conn = conn
        self.interval_us = int(1e6 / rate_hz)
        self.lpos, self.att, self.servo = [], [], []
        self.press = {"SCALED_PRESSURE": [], "SCALED_PRESSURE2": []}  # message -> [(t, Pa)]
        self.depth_m = None        # latest ArduSub depth (GLOBAL_POSITION_INT, else LOCAL_POSITION_NED z)
        self.t_ap = None           # latest autopilot boot time (s)
        self.mode = None           # latest autopilot custom_mode
        self.armed = None
        self.rovctl_seen = False   # a HEARTBEAT from component 191
        self.texts = []            # (t, text) STATUSTEXT from the autopilot
        self.tickers = []          # [period_s, next_s, fn]
        self.next_request = 0.0

    def ticker(self, period_s, fn):
        t = [period_s, 0.0, fn]
        self.tickers.append(t)
        return t

    def drop(self, t):
        if t in self.tickers:
            self.tickers.remove(t)

    def request(self):
        for msg_id in self.STREAMS:
            self.conn.mav.command_long_send(self.conn.target_system, self.conn.target_component,
                                            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, self.interval_us,
                                            0, 0, 0, 0, 0)

    def _take(self, m):
        if m.get_srcSystem() != self.conn.target_system:
            return
        typ = m.get_type()
        comp = m.get_srcComponent()
        if typ == "HEARTBEAT":
            if comp == hm.ROVCTL_COMPID:
                self.rovctl_seen = True
            elif comp == self.conn.target_component:
                self.mode = m.custom_mode
                self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            return
        if comp != self.conn.target_component:
            return
        if typ == "LOCAL_POSITION_NED":
            self.t_ap = m.time_boot_ms / 1000.0
            self.lpos.append((self.t_ap, m.x, m.y, m.z))
            if self.depth_m is None:
                self.depth_m = m.z
        elif typ == "ATTITUDE":
            self.t_ap = m.time_boot_ms / 1000.0
            self.att.append((self.t_ap, m.roll, m.pitch, m.yaw))
        elif typ in self.press:
            if self.t_ap is not None:
                self.press[typ].append((m.time_boot_ms / 1000.0, m.press_abs * 100.0))
        elif typ == "GLOBAL_POSITION_INT":
            self.t_ap = m.time_boot_ms / 1000.0
            self.depth_m = -m.relative_alt / 1000.0
        elif typ == "SERVO_OUTPUT_RAW" and m.port == 0:
            t = m.time_usec / 1e6
            if self.t_ap is not None:  # time_usec is a uint32: unwrap it next to the ms clock
                wrap = 2 ** 32 / 1e6
                t += round((self.t_ap - t) / wrap) * wrap
            self.servo.append((t, [getattr(m, f"servo{n}_raw") for n in range(1, OUTPUTS + 1)]))
        elif typ == "STATUSTEXT":
            self.texts.append((self.t_ap, m.text))

    def pump(self, seconds, until=None):
        """Read for `seconds` (running the tickers); stop early when until() is true. Returns until()'s last
        value (True when it stopped early)."""
        end = time.time() + seconds
        while True:
            now = time.time()
            if now >= self.next_request:  # re-assert: rates are per link, and other clients may change them
                self.request()
                self.next_request = now + 10.0
            for t in list(self.tickers):
                if now >= t[1]:
                    t[1] = now + t[0]
                    t[2]()
            m = self.conn.recv_match(blocking=True, timeout=0.02)
            while m is not None:
                self._take(m)
                m = self.conn.recv_match(blocking=False)
            if until is not None and until():
                return True
            if time.time() >= end:
                return False

    def pose(self):
        if not self.lpos or not self.att:
            return None
        _, x, y, _ = self.lpos[-1]
        return x, y, math.degrees(self.att[-1][3])


# -- metrics ----------------------------------------------------------------------------------------------------

def in_window(samples, t0, t1):
    return [s for s in samples if t0 <= s[0] <= t1]


def rms(values):
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else None


def pwm_figures(servo):
    """PWM variation (us/s per thruster) and thrust-sign reversals (1/s per thruster) over the samples."""
    if len(servo) < 2:
        return None, None
    span = servo[-1][0] - servo[0][0]
    if span <= 0:
        return None, None
    total_var = 0.0
    reversals = 0
    for k in range(OUTPUTS):
        sign = 0
        prev = servo[0][1][k]
        for _, pwm in servo:
            total_var += abs(pwm[k] - prev)
            prev = pwm[k]
            d = pwm[k] - 1500
            s = 1 if d > DEAD_BAND_US else (-1 if d < -DEAD_BAND_US else 0)
            if s != 0:
                if sign != 0 and s != sign:
                    reversals += 1
                sign = s
    return total_var / span / OUTPUTS, reversals / span / OUTPUTS


def step_figures(samples, t_step, target, step):
    """2 % settling time (s after t_step; None if outside the band at the end) and overshoot (% of the step)
    from (t, error) samples, error = value - target."""
    if not samples or step == 0:
        return None, None
    band = 0.02 * abs(step)
    last_out = None
    for t, e in samples:
        if abs(e) > band:
            last_out = t
    settle = None
    if abs(samples[-1][1]) <= band:
        settle = 0.0 if last_out is None else last_out - t_step
    sgn = 1.0 if step > 0 else -1.0
    overshoot = max(0.0, max(e * sgn for _, e in samples)) / abs(step) * 100.0
    return settle, overshoot


def frame_offset(rec, frame, w0, w1):
    """rovctl's depth is (p - p0)/(rho g) from its depth sensor; ArduSub's LOCAL_POSITION_NED z counts from
    its EKF origin, which is not the surface (SITL sets it ~19 s after boot, the vehicle settling). The two
    frames differ by a constant: the mean over the window of ArduSub's own barometer reading, turned into
    depth with rovctl's p0 and density, minus the mean z. Adding it to z judges rovctl in its own frame with
    ArduSub's smooth z (the barometer's noise stays out of the figures)."""
    if frame is None:
        return 0.0
    sensor, p0_pa, rho_g = frame
    pz = [(pa - p0_pa) / rho_g for _, pa in in_window(rec.press.get(sensor, []), w0, w1)]
    lz = [z for _, _, _, z in in_window(rec.lpos, w0, w1)]
    if len(pz) < 10 or not lz:
        return 0.0
    return sum(pz) / len(pz) - sum(lz) / len(lz)


def horizontal_split(lp, x0, y0):
    """The horizontal error's steady part (distance of the mean position from the target) and its wander
    (RMS about that mean); their squares add up to the RMS's."""
    if not lp:
        return {"horiz_mean_offset_m": None, "horiz_wander_rms_m": None}
    mx = sum(x for _, x, _, _ in lp) / len(lp)
    my = sum(y for _, _, y, _ in lp) / len(lp)
    return {
        "horiz_mean_offset_m": math.hypot(mx - x0, my - y0),
        "horiz_wander_rms_m": rms([math.hypot(x - mx, y - my) for _, x, y, _ in lp]),
    }


def figures(rec, marks, target_hold, target_step, window_s, frame=None):
    """All figures of one run. marks (autopilot clock): t_hold (hold goto accepted), t_hold_end (just
    before the step goto), t_step (step goto accepted), t_end. frame: (depth-sensor message, p0 Pa, rho g)
    of a rovctl run, to judge its depth in its own frame (frame_offset); None: ArduSub's z as it is."""
    x0, y0, z0, yaw0 = target_hold
    _, _, z1, yaw1 = target_step
    w0, w1 = marks["t_hold_end"] - window_s, marks["t_hold_end"]
    lp = in_window(rec.lpos, w0, w1)
    at = in_window(rec.att, w0, w1)
    sv = in_window(rec.servo, w0, w1)
    dz_frame = frame_offset(rec, frame, w0, w1)
    lp = [(t, x, y, z + dz_frame) for t, x, y, z in lp]
    dz = [z - z0 for _, _, _, z in lp]
    f = {
        "depth_frame_offset_m": dz_frame,
        "samples_station": {"local_position_ned": len(lp), "attitude": len(at), "servo_output_raw": len(sv)},
        "depth_rms_m": rms(dz),
        "depth_mean_m": (sum(dz) / len(dz)) if dz else None,
        "depth_max_m": max((abs(v) for v in dz), default=None),
        "horiz_rms_m": rms([math.hypot(x - x0, y - y0) for _, x, y, _ in lp]),
        # The RMS split into a steady offset of the mean position and the wander about it.
        **horizontal_split(lp, x0, y0),
        "yaw_rms_deg": rms([wrap_deg(math.degrees(yaw) - yaw0) for _, _, _, yaw in at]),
    }
    f["pwm_var_us_s"], f["reversals_s"] = pwm_figures(sv)
    s0, s1 = marks["t_step"], marks["t_end"]
    lp = [(t, x, y, z + dz_frame) for t, x, y, z in in_window(rec.lpos, s0, s1)]
    at = in_window(rec.att, s0, s1)
    sv = in_window(rec.servo, s0, s1)
    dstep = z1 - z0
    ystep = wrap_deg(yaw1 - yaw0)
    f["step_depth_settle_s"], f["step_depth_overshoot_pct"] = step_figures(
        [(t, z - z1) for t, _, _, z in lp], s0, z1, dstep)
    f["step_yaw_settle_s"], f["step_yaw_overshoot_pct"] = step_figures(
        [(t, wrap_deg(math.degrees(yaw) - yaw1)) for t, _, _, yaw in at], s0, yaw1, ystep)
    f["step_pwm_var_us_s"], f["step_reversals_s"] = pwm_figures(sv)
    f["step_final_depth_error_m"] = (lp[-1][3] - z1) if lp else None
    f["step_final_yaw_error_deg"] = wrap_deg(math.degrees(at[-1][3]) - yaw1) if at else None
    return f


# -- runs -------------------------------------------------------------------------------------------------------

class Bench:
    def __init__(self, args):
        self.a = args
        self.tmp = tempfile.mkdtemp(prefix="rovctl-sitl-bench-")  # configs, state files, telemetry
        self.out = args.out or tempfile.mkdtemp(prefix="rovctl-sitl-bench-logs-")  # rovctl's logs, kept
        os.makedirs(self.out, exist_ok=True)
        self.mon = None
        self.rec = None
        self.proc = None
        self.proc_log = None
        self.links = []

    # ---- links
    def open_monitor(self):
        self.mon = hm.connect(self.a.monitor, 115200, self.a.wake, 30.0)
        self.rec = Recorder(self.mon)
        self.rec.pump(1.0)

    def open_gcs(self):
        """A ground station: HEARTBEAT and MANUAL_CONTROL at rest from system id 255 at 5 Hz."""
        gcs = hm.open_link(self.a.gcs, 115200, None, 15.0, source_system=255,
                           source_component=hm.OPERATOR_COMPID)
        self.links.append(gcs)

        def beat():
            hm.gcs_heartbeat(gcs)
            gcs.mav.manual_control_send(self.mon.target_system, 0, 0, 500, 0, 0)

        def drain():
            while gcs.recv_match(blocking=False) is not None:
                pass
        tickers = [self.rec.ticker(0.2, beat), self.rec.ticker(0.05, drain)]
        return gcs, tickers

    def close_gcs(self, gcs, tickers):
        for t in tickers:
            self.rec.drop(t)
        try:
            gcs.close()
        except OSError:
            pass
        if gcs in self.links:
            self.links.remove(gcs)

    def set_mode(self, mode, timeout=5.0):
        self.mon.mav.set_mode_send(self.mon.target_system, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
        if not self.rec.pump(timeout, until=lambda: self.rec.mode == mode):
            raise BenchError(f"the autopilot did not change to mode {mode} (still {self.rec.mode}); "
                             f"last messages: {[t for _, t in self.rec.texts[-3:]]}")

    def arm(self, want, timeout=10.0):
        self.mon.mav.command_long_send(self.mon.target_system, self.mon.target_component,
                                       mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1 if want else 0,
                                       0, 0, 0, 0, 0, 0)
        if not self.rec.pump(timeout, until=lambda: self.rec.armed == want):
            raise BenchError(f"{'arming' if want else 'disarming'} failed; last messages: "
                             f"{[t for _, t in self.rec.texts[-3:]]}")

    # ---- getting the vehicle ready
    def wait_position(self):
        start = time.time()
        if not self.rec.pump(self.a.position_timeout, until=lambda: self.rec.pose() is not None):
            raise BenchError(f"no LOCAL_POSITION_NED within {self.a.position_timeout:.0f} s (SITL's EKF not "
                             f"using GPS yet?)")
        waited = time.time() - start
        if waited > 2:
            print(f"   horizontal position after {waited:.0f} s")

    def surface(self):
        """Back to the surface with ArduSub's SURFACE mode, then disarmed and in MANUAL."""
        self.rec.pump(1.0)
        if self.rec.depth_m is None or self.rec.depth_m < 0.15:
            return
        print(f"-- surfacing from {self.rec.depth_m:.2f} m (ArduSub SURFACE mode)")
        gcs, tickers = self.open_gcs()
        try:
            self.rec.pump(1.0)
            self.set_mode(hm.MANUAL_MODE)
            self.arm(True)
            self.set_mode(SURFACE_MODE)
            self.rec.pump(90.0, until=lambda: (self.rec.depth_m is not None and self.rec.depth_m < 0.05)
                          or self.rec.mode == ALT_HOLD_MODE)
            if self.rec.armed:
                self.arm(False)
            self.set_mode(hm.MANUAL_MODE)
        finally:
            self.close_gcs(gcs, tickers)
        self.rec.pump(3.0)  # settle at the surface before the next start calibrates there
        print(f"   at {self.rec.depth_m:.2f} m" if self.rec.depth_m is not None else "   depth unknown")

    # ---- rovctl
    def rovctl_config(self, kind):
        with open(self.a.config, encoding="utf-8") as f:
            text = f.read()
        new, n = re.subn(r'(?m)^controller\s*=\s*"[a-z]+"', f'controller = "{kind}"', text)
        if n != 1:
            raise BenchError(f"{self.a.config}: no single [control] controller = \"...\" line to set")
        # Relative vehicle file paths are relative to the config: point them back at the original's directory.
        base = os.path.dirname(os.path.abspath(self.a.config))
        new = re.sub(r'(?m)^(params|thrusters|control|mpc)\s*=\s*"(?!builtin:|/)([^"]+)"',
                     lambda m: f'{m.group(1)} = "{os.path.join(base, m.group(2))}"', new)
        path = os.path.join(self.tmp, f"rovctl-{kind}.toml")
        with open(path, "w", encoding="utf-8") as f:
            f.write(new)
        r = subprocess.run([self.a.rovctl, "check-config", path], capture_output=True, text=True)
        if r.returncode != 0:
            raise BenchError(f"rovctl check-config {path}: {r.stdout}{r.stderr}")
        return path

    def start_rovctl(self, kind):
        cfg = self.rovctl_config(kind)
        state = os.path.join(self.tmp, f"state-{kind}.json")
        teldir = os.path.join(self.tmp, f"telemetry-{kind}")
        log = os.path.join(self.out, f"rovctl-{kind}.log")
        cmd = [self.a.rovctl, "run", "--config", cfg, "--autopilot", self.a.autopilot,
               "--operator", f"udpin:127.0.0.1:{self.a.operator_port}", "--state-file", state,
               "--telemetry-dir", teldir]
        print(f"-- starting: {' '.join(cmd)}")
        self.proc_log = open(log, "w", encoding="utf-8")
        self.proc = subprocess.Popen(cmd, stdout=self.proc_log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        self.proc.bench = {"log": log, "state": state, "config": cfg, "telemetry": teldir}

        def ready():
            if self.proc.poll() is not None:
                return True
            with open(log, encoding="utf-8", errors="replace") as f:
                return "running:" in f.read()
        self.rec.pump(60.0, until=ready)
        if self.proc.poll() is not None:
            raise BenchError(f"rovctl exited during start-up (status {self.proc.returncode}):\n"
                             + tail(log))
        if not ready():
            raise BenchError("rovctl not running 60 s after start:\n" + tail(log))

    def stop_rovctl(self):
        """SIGTERM, wait up to 25 s (then SIGKILL and `rovctl neutral`). Returns the exit status."""
        p = self.proc
        if p is None:
            return None
        self.proc = None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            end = time.time() + 25.0
            while p.poll() is None and time.time() < end:
                self.rec.pump(0.2) if self.rec else time.sleep(0.2)
            if p.poll() is None:
                print("!! rovctl did not exit within 25 s of SIGTERM: SIGKILL, then rovctl neutral")
                p.kill()
                p.wait()
                subprocess.run([self.a.rovctl, "neutral", "--config", p.bench["config"], "--autopilot",
                                self.a.autopilot, "--state-file", p.bench["state"]])
        if self.proc_log:
            self.proc_log.close()
            self.proc_log = None
        return p.returncode

    def run_rovctl(self, kind):
        snap = hm.snapshot(self.mon)
        self.start_rovctl(kind)
        op = hm.open_operator(f"udpout:127.0.0.1:{self.a.operator_port}")
        self.links.append(op)
        answers = []

        def op_drain():
            m = op.recv_match(blocking=False)
            while m is not None:
                if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == hm.ROVCTL_COMPID:
                    answers.append(m.text)
                m = op.recv_match(blocking=False)
        tickers = [self.rec.ticker(1.0, lambda: hm.gcs_heartbeat(op)), self.rec.ticker(0.02, op_drain)]
        result = {"controller": kind, "log": self.proc.bench["log"]}
        try:
            self.rec.pump(2.0)
            self.set_mode(hm.MANUAL_MODE)
            self.arm(True)

            def goto(x, y, z, yaw_deg, what):
                for attempt in range(15):
                    answers.clear()
                    hm.send_goto(op, x, y, z, math.radians(wrap_deg(yaw_deg)))
                    self.rec.pump(2.0, until=lambda: any("accepted" in a or "refused" in a for a in answers))
                    said = [a for a in answers if "accepted" in a or "refused" in a]
                    if said and "accepted" in said[0]:
                        print(f"   {what}: {said[0]}")
                        return
                    print(f"   {what}, attempt {attempt + 1}: {said[0] if said else 'no answer'}")
                    self.rec.pump(1.0)
                raise BenchError(f"rovctl did not accept the {what}")

            marks, hold, step = self.fly(goto)
            result.update(figures(self.rec, marks, hold, step, self.a.window, self.rovctl_frame()))
            answers.clear()
            op.mav.command_long_send(hm.VEHICLE_SYSID, hm.ROVCTL_COMPID, mavlink.MAV_CMD_NAV_GUIDED_ENABLE,
                                     0, 0, 0, 0, 0, 0, 0, 0)
            self.rec.pump(1.0)
            self.arm(False)
        finally:
            for t in tickers:
                self.rec.drop(t)
            status = self.stop_rovctl()
            op.close()
            self.links.remove(op)
        result["rovctl_exit_status"] = status
        self.rec.pump(1.0)
        now = hm.snapshot(self.mon)
        bad = [f"{k} = {now[k]}, was {snap[k]}" for k in hm.servo_param_names()
               if now[k] is None or abs(now[k] - snap[k]) > 1e-3]
        result["parameters_restored"] = not bad
        with open(result["log"], encoding="utf-8", errors="replace") as f:
            log = f.read()
        result["log_warnings"] = sum(1 for line in log.splitlines() if " WARN " in line)
        result["log_errors"] = sum(1 for line in log.splitlines() if " ERROR " in line)
        result["log_depth_restarts"] = log.count("disagreed with the filter")
        print(f"   rovctl exited with status {status}; parameters "
              + ("restored" if not bad else "NOT RESTORED: " + "; ".join(bad)))
        return result

    def rovctl_frame(self):
        """(depth-sensor message, p0 Pa, rho g) of the running rovctl: the sensor and density from its
        config, p0 from its log line "surface pressure p0 N Pa from ..."; None if the log has no p0."""
        with open(self.proc.bench["config"], encoding="utf-8") as f:
            cfg = f.read()
        sensor = re.search(r'^\s*depth_sensor\s*=\s*"(\w+)"', cfg, re.M)
        rho = re.search(r'^\s*water_density_kg_m3\s*=\s*([0-9.]+)', cfg, re.M)
        with open(self.proc.bench["log"], encoding="utf-8", errors="replace") as f:
            p0 = re.search(r"surface pressure p0 ([0-9.]+) Pa from", f.read())
        if p0 is None:
            return None
        return (sensor.group(1) if sensor else "SCALED_PRESSURE2", float(p0.group(1)),
                (float(rho.group(1)) if rho else 1000.0) * 9.80665)

    def run_guided(self):
        gcs, tickers = self.open_gcs()
        result = {"controller": "guided"}
        target = {"v": None}

        def send_target():
            if target["v"] is not None:
                x, y, z, yaw_deg = target["v"]
                hm.send_goto(gcs, x, y, z, math.radians(wrap_deg(yaw_deg)), hm.TYPEMASK_POS_YAW,
                             target=(self.mon.target_system, self.mon.target_component))
        tickers.append(self.rec.ticker(0.5, send_target))
        try:
            self.rec.pump(2.0)
            self.set_mode(hm.MANUAL_MODE)
            self.arm(True)
            self.set_mode(GUIDED_MODE)

            def goto(x, y, z, yaw_deg, what):
                target["v"] = (x, y, z, yaw_deg)
                send_target()
                print(f"   {what}: SET_POSITION_TARGET_LOCAL_NED N{x:.2f} E{y:.2f} D{z:.2f} Y{yaw_deg:.0f}")

            marks, hold, step = self.fly(goto)
            result.update(figures(self.rec, marks, hold, step, self.a.window))
            if self.rec.mode != GUIDED_MODE:
                raise BenchError(f"ArduSub left GUIDED during the run (mode {self.rec.mode}); messages: "
                                 f"{[t for _, t in self.rec.texts[-5:]]}")
            target["v"] = None
            self.arm(False)
            self.set_mode(hm.MANUAL_MODE)
        finally:
            self.close_gcs(gcs, tickers)
        return result

    def fly(self, goto):
        """Hold at --depth for --hold s, then the step, held --step-hold s. Returns the marks and targets."""
        x0, y0, yaw0 = self.rec.pose()
        hold = (x0, y0, self.a.depth, yaw0)
        step = (x0, y0, self.a.depth + self.a.step_depth, wrap_deg(yaw0 + self.a.step_yaw) % 360.0)
        goto(*hold, f"hold N{x0:.2f} E{y0:.2f} D{self.a.depth:.2f} Y{yaw0 % 360:.0f}")
        marks = {"t_hold": self.rec.t_ap}
        self.report(self.a.hold, hold)
        marks["t_hold_end"] = self.rec.t_ap
        goto(*step, f"step to D{step[2]:.2f} Y{step[3]:.0f}")
        marks["t_step"] = self.rec.t_ap
        self.report(self.a.step_hold, step)
        marks["t_end"] = self.rec.t_ap
        return marks, hold, step

    def report(self, seconds, target):
        end = time.time() + seconds
        while time.time() < end:
            self.rec.pump(min(10.0, end - time.time()))
            if self.rec.lpos and self.rec.att:
                _, x, y, z = self.rec.lpos[-1]
                yaw = math.degrees(self.rec.att[-1][3])
                print(f"   t={self.rec.t_ap:7.1f} depth {z:5.2f} m (error {z - target[2]:+.2f}), horizontal "
                      f"{math.hypot(x - target[0], y - target[1]):.2f} m, yaw error "
                      f"{wrap_deg(yaw - target[3]):+.1f} deg")

    def cleanup(self):
        try:
            self.stop_rovctl()
        except Exception as e:  # noqa: BLE001 - best effort on the way out
            print(f"!! stopping rovctl: {e}")
        for c in self.links:
            try:
                c.close()
            except OSError:
                pass
        if self.mon is not None:
            try:
                if self.rec.armed:
                    hm.arm(self.mon, False)
            except Exception:  # noqa: BLE001
                pass
        if not self.a.keep:
            shutil.rmtree(self.tmp, ignore_errors=True)


def tail(path, n=20):
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return "".join(f.readlines()[-n:])
    except OSError:
        return ""


# -- table ------------------------------------------------------------------------------------------------------

ROWS = [
    ("station keeping (last {w:.0f} s of the hold)", None, None),
    ("depth frame offset m (rovctl's - z)", "depth_frame_offset_m", "{:+.3f}"),
    ("depth RMS m", "depth_rms_m", "{:.3f}"),
    ("depth mean error m", "depth_mean_m", "{:+.3f}"),
    ("depth max |error| m", "depth_max_m", "{:.3f}"),
    ("horizontal RMS m", "horiz_rms_m", "{:.3f}"),
    ("  of which steady offset m", "horiz_mean_offset_m", "{:.3f}"),
    ("  and wander RMS m", "horiz_wander_rms_m", "{:.3f}"),
    ("yaw RMS deg", "yaw_rms_deg", "{:.2f}"),
    ("PWM variation us/s per thruster", "pwm_var_us_s", "{:.1f}"),
    ("sign reversals /s per thruster", "reversals_s", "{:.2f}"),
    ("step ({sd:+.1f} m, {sy:+.0f} deg; {s:.0f} s window)", None, None),
    ("depth 2 % settling s", "step_depth_settle_s", "{:.1f}"),
    ("depth overshoot %", "step_depth_overshoot_pct", "{:.1f}"),
    ("yaw 2 % settling s", "step_yaw_settle_s", "{:.1f}"),
    ("yaw overshoot %", "step_yaw_overshoot_pct", "{:.1f}"),
    ("depth error at the end m", "step_final_depth_error_m", "{:+.3f}"),
    ("PWM variation us/s per thruster", "step_pwm_var_us_s", "{:.1f}"),
    ("sign reversals /s per thruster", "step_reversals_s", "{:.2f}"),
    ("shutdown", None, None),
    ("rovctl exit status", "rovctl_exit_status", "{}"),
    ("parameters restored", "parameters_restored", "{}"),
]


def table(results, args, rows=ROWS):
    names = [r["controller"] for r in results]
    width = 34
    lines = [f"{'':<{width}}" + "".join(f"{n:>12}" for n in names)]
    for label, key, fmt in rows:
        if key is None:
            lines.append(label.format(w=args.window, sd=args.step_depth, sy=args.step_yaw, s=args.step_hold))
            continue
        cells = []
        for r in results:
            v = r.get(key, "n/a")
            if key not in r and r["controller"] == "guided" and key.startswith(("rovctl", "param")):
                cells.append("-")
            elif v is None:
                cells.append("-")
            elif isinstance(v, str):
                cells.append(v)
            else:
                cells.append(fmt.format(v))
        lines.append(f"  {label:<{width - 2}}" + "".join(f"{c:>12}" for c in cells))
    if any(n in BASELINE for n in names):
        lines.append("reference note (2026-12-17): " + "; ".join(
            f"{n} {BASELINE[n]['depth_rms_m']} m, {BASELINE[n]['pwm_var_us_s']} us/s, "
            f"{BASELINE[n]['reversals_s']} rev/s" for n in names if n in BASELINE))
    return "\n".join(lines)


# -- replay: the same station-keeping figures from a recorded .tlog ---------------------------------------------

def replay(path, hold_s, window_s):
    """Station-keeping figures from a .tlog with ArduSub's telemetry and the setpoints sent to rovctl (e.g.
    rovctl's own recording): each SET_POSITION_TARGET_LOCAL_NED to component 191 starts a segment, judged over
    the last window_s of its first hold_s. Times are the tlog's."""
    log = mavutil.mavlink_connection(path)

    class Samples:
        lpos, att, servo = [], [], []
    rec = Samples()
    setpoints = []
    t_last = None
    while True:
        m = log.recv_match()
        if m is None:
            break
        t, typ = m._timestamp, m.get_type()
        t_last = t
        if typ == "SET_POSITION_TARGET_LOCAL_NED" and m.target_component == hm.ROVCTL_COMPID:
            setpoints.append((t, m.x, m.y, m.z, math.degrees(m.yaw)))
        elif m.get_srcComponent() != 1:
            continue
        elif typ == "LOCAL_POSITION_NED":
            rec.lpos.append((t, m.x, m.y, m.z))
        elif typ == "ATTITUDE":
            rec.att.append((t, m.roll, m.pitch, m.yaw))
        elif typ == "SERVO_OUTPUT_RAW" and m.port == 0:
            rec.servo.append((t, [getattr(m, f"servo{n}_raw") for n in range(1, OUTPUTS + 1)]))
    results = []
    for i, (t0, x, y, z, yaw) in enumerate(setpoints):
        t1 = min(t0 + hold_s, setpoints[i + 1][0] if i + 1 < len(setpoints) else t_last)
        marks = {"t_hold": t0, "t_hold_end": t1, "t_step": t1, "t_end": t1}
        f = figures(rec, marks, (x, y, z, yaw), (x, y, z, yaw), min(window_s, t1 - t0))
        f = {k: v for k, v in f.items() if not k.startswith("step")}
        f["controller"] = f"setpoint {i + 1}"
        f["setpoint"] = f"N{x:.2f} E{y:.2f} D{z:.2f} Y{yaw:.0f}"
        results.append(f)
    return results


# -- main -------------------------------------------------------------------------------------------------------

def tcp_target(addr):
    """(host, port) of a tcp:/tcpout: address, else None."""
    m = re.match(r"^(?:tcp|tcpout):([^:]+):(\d+)$", addr)
    return (m.group(1), int(m.group(2))) if m else None


def sitl_present(addr):
    hp = tcp_target(addr)
    if hp is None:
        return True  # not a TCP address: the monitor connection will tell
    try:
        with socket.create_connection(hp, timeout=2.0):
            return True
    except OSError:
        return False


def main():
    repo = os.path.dirname(HERE)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[1:]))
    ap.add_argument("--only", default="pid,mpc,guided", help="runs, comma-separated: pid, mpc, guided")
    ap.add_argument("--json", metavar="FILE", help="write the figures (and the settings) to FILE")
    ap.add_argument("--hold", type=float, default=60.0, help="station keeping at --depth, s (60)")
    ap.add_argument("--window", type=float, default=40.0, help="judged: the last S s of the hold (40)")
    ap.add_argument("--step-hold", type=float, default=30.0, help="hold after the step, s (30)")
    ap.add_argument("--depth", type=float, default=1.5, help="station-keeping depth, m (1.5)")
    ap.add_argument("--step-depth", type=float, default=1.0, help="depth step, m (1.0)")
    ap.add_argument("--step-yaw", type=float, default=90.0, help="yaw step, deg (90)")
    ap.add_argument("--autopilot", default="tcpout:127.0.0.1:5760", help="rovctl's link (rovctl syntax)")
    ap.add_argument("--monitor", default="tcp:127.0.0.1:5762", help="this script's telemetry link (pymavlink)")
    ap.add_argument("--gcs", help="the GUIDED run's ground-station link, pymavlink syntax (default: the "
                    "--autopilot address as tcp:HOST:PORT)")
    ap.add_argument("--wake", help="SITL's SERIAL0 to connect to once if --monitor refuses (default: the "
                    "--autopilot address; 'none' to disable)")
    ap.add_argument("--operator-port", type=int, default=14601, help="rovctl's operator UDP port (14601)")
    ap.add_argument("--position-timeout", type=float, default=180.0,
                    help="wait this long for ArduSub's LOCAL_POSITION_NED (180 s)")
    ap.add_argument("--config", default=os.path.join(repo, "hil", "rovctl-sitl.toml"),
                    help="rovctl config the runs start from (its [control] controller is replaced)")
    ap.add_argument("--rovctl", default=os.environ.get("ROVCTL") or os.path.join(repo, "target", "release",
                                                                                  "rovctl"))
    ap.add_argument("--out", help="directory for rovctl's logs (default: the temporary directory, removed)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary directory (configs, state, "
                    "telemetry)")
    ap.add_argument("--replay", metavar="TLOG", help="no SITL: the station-keeping figures of each setpoint "
                    "segment of a recorded .tlog (a check of the figures' definitions)")
    args = ap.parse_args()

    if args.replay:
        results = replay(args.replay, args.hold, args.window)
        for r in results:
            print(f"{r['controller']}: {r['setpoint']}")
        print(table(results, args, ROWS[:8]))
        return 0

    runs = [r.strip() for r in args.only.split(",") if r.strip()]
    if not runs or any(r not in RUNS for r in runs):
        print(f"--only: comma-separated from {', '.join(RUNS)}", file=sys.stderr)
        return 2
    runs = [r for r in RUNS if r in runs]
    if args.window > args.hold:
        print("--window must not exceed --hold", file=sys.stderr)
        return 2
    ap_tcp = tcp_target(args.autopilot)
    if args.gcs is None:
        if ap_tcp is None:
            print("--gcs is needed when --autopilot is not a tcpout: address", file=sys.stderr)
            return 2
        args.gcs = f"tcp:{ap_tcp[0]}:{ap_tcp[1]}"
    if args.wake is None:
        args.wake = f"tcp:{ap_tcp[0]}:{ap_tcp[1]}" if ap_tcp else None
    elif args.wake == "none":
        args.wake = None
    if any(r in ("pid", "mpc") for r in runs) and not os.access(args.rovctl, os.X_OK):
        print(f"no rovctl binary at {args.rovctl} (cargo build --release, or --rovctl / ROVCTL)",
              file=sys.stderr)
        return 2

    probe = args.autopilot if ap_tcp else args.monitor
    if not sitl_present(probe):
        print(f"SITL not running at {probe}; skipped")
        return 0

    bench = Bench(args)

    def on_term(*_):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, on_term)
    results = []
    code = 0
    version = None
    if os.access(args.rovctl, os.X_OK):
        r = subprocess.run([args.rovctl, "--version"], capture_output=True, text=True)
        version = r.stdout.strip()
    try:
        print(f"== SITL bench: {', '.join(runs)}; rovctl {version or '-'}; monitor {args.monitor}")
        bench.open_monitor()
        bench.wait_position()
        for kind in runs:
            print(f"== {kind}")
            bench.surface()
            try:
                res = bench.run_guided() if kind == "guided" else bench.run_rovctl(kind)
            except BenchError as e:
                print(f"!! {kind}: {e}")
                res = {"controller": kind, "error": str(e)}
                code = 1
                bench.stop_rovctl()
            if kind != "guided" and (res.get("rovctl_exit_status") not in (0, None) or
                                     res.get("parameters_restored") is False):
                code = 1
            results.append(res)
        bench.surface()
    except hm.LinkError as e:
        print(f"!! link: {e}", file=sys.stderr)
        code = 2
    except BenchError as e:
        print(f"!! {e}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        print("!! interrupted", file=sys.stderr)
        code = 1
    finally:
        bench.cleanup()
    if results:
        print()
        print(table(results, args))
    if args.json:
        doc = {"rovctl_version": version, "settings": {k: v for k, v in vars(args).items()},
               "results": results}
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
        print(f"figures written to {args.json}")
    print(f"rovctl logs in {bench.out}" + (f"; configs, state, telemetry in {bench.tmp}" if args.keep else ""))
    return code


if __name__ == "__main__":
    sys.exit(main())
