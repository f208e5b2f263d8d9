#!/usr/bin/env python3
"""Command latency: how long after rovctl sent a thruster command ArduSub reported it on its outputs.

    hil/command-latency.py TLOG [--json]

TLOG is the recording `rovctl run` writes (telemetry.dir/rovctl.tlog): every frame rovctl sent and
received, each stamped with rovctl's own clock on the way out or in. rovctl's command is its
RC_CHANNELS_OVERRIDE (channels 1-8 = the thrusters' PWMs); ArduSub's outputs are SERVO_OUTPUT_RAW
(servo1..8_raw). For each SERVO_OUTPUT_RAW the latest command before it with the same eight PWMs is
its source, and the latency is the report's arrival less the command's departure: the command's way in
(link, ArduSub's loop, the deadman script) plus the report's way out, on one clock. It is an upper bound
of the command path alone, which is what a plant model's transport delay stands for (bench.toml
`[plant] command_delay_s`). Reports whose PWMs match no command of the last 0.3 s (neutral, another
source) are left out and counted.

Needs pymavlink. Exit status 2 when the recording has no matched pair.
"""

import argparse
import bisect
import json
import sys

from pymavlink import mavutil

WINDOW_S = 0.3


def latencies(path):
    log = mavutil.mavlink_connection(path)
    sent, times, reports = [], [], []
    while True:
        msg = log.recv_match(type=["RC_CHANNELS_OVERRIDE", "SERVO_OUTPUT_RAW"], blocking=False)
        if msg is None:
            break
        if msg.get_type() == "RC_CHANNELS_OVERRIDE":
            sent.append(tuple(getattr(msg, f"chan{i}_raw") for i in range(1, 9)))
            times.append(msg._timestamp)
        else:
            reports.append((msg._timestamp, tuple(getattr(msg, f"servo{i}_raw") for i in range(1, 9))))
    matched, unmatched = [], 0
    for t_in, pwm in reports:
        j = bisect.bisect_left(times, t_in) - 1
        while j >= 0 and t_in - times[j] < WINDOW_S and sent[j] != pwm:
            j -= 1
        if j >= 0 and t_in - times[j] < WINDOW_S and sent[j] == pwm:
            matched.append(t_in - times[j])
        else:
            unmatched += 1
    return matched, unmatched


def percentile(sorted_values, q):
    i = min(len(sorted_values) - 1, max(0, round(q / 100.0 * (len(sorted_values) - 1))))
    return sorted_values[i]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("tlog")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    matched, unmatched = latencies(a.tlog)
    if not matched:
        print(f"{a.tlog}: no SERVO_OUTPUT_RAW matches a command sent in the {WINDOW_S} s before it",
              file=sys.stderr)
        return 2
    ms = sorted(1e3 * v for v in matched)
    out = {
        "reports_matched": len(ms),
        "reports_unmatched": unmatched,
        "latency_ms_p5": percentile(ms, 5),
        "latency_ms_p50": percentile(ms, 50),
        "latency_ms_p95": percentile(ms, 95),
    }
    if a.json:
        print(json.dumps(out))
    else:
        print(f"{len(ms)} reports matched ({unmatched} not): command -> SERVO_OUTPUT_RAW "
              f"p5 {out['latency_ms_p5']:.1f}, median {out['latency_ms_p50']:.1f}, "
              f"p95 {out['latency_ms_p95']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
