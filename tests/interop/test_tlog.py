#!/usr/bin/env python3
"""Read a .tlog written by rovctl with pymavlink, the reference MAVLink implementation.

    python tests/interop/test_tlog.py FILE [--sample]
    python tests/interop/test_tlog.py [--rovctl target/release/rovctl]


Always checked: pymavlink's tlog reader (mavutil.mavlink_connection on a .tlog file) parses every frame
(no BAD_DATA, no bytes skipped), every timestamp lies between 2015 and 2100 and the timestamps never go
backwards. With --sample, FILE must be the output of `cargo run --release --example write_tlog -- FILE`
and the exact message sequence, types, senders, field values and timestamps of that pattern are checked
(recomputed here from the pattern's description in examples/write_tlog.rs, not read from Rust).
Without FILE (the form .ci/run uses) the sample is written first by the write_tlog example binary that
`cargo test --release` builds next to rovctl (BIN_DIR/examples/write_tlog), or by `cargo run --release
--example write_tlog` when that binary is missing, into a temporary file, and checked with --sample.

Exit status 0 when everything holds, 1 otherwise (2 for bad usage or a missing pymavlink).
"""

import argparse
import os
import subprocess
import sys
import tempfile

os.environ.setdefault("MAVLINK20", "1")  # parse MAVLink 2 frames with the ardupilotmega dialect

try:
    from pymavlink import mavutil
except ImportError:  # pragma: no cover
    print("test_tlog.py: pymavlink is not installed (pip install pymavlink)", file=sys.stderr)
    sys.exit(2)

T_MIN_S = 1420070400.0  # 2015-01-01
T_MAX_S = 4102444800.0  # 2100-01-01

# The sample pattern of examples/write_tlog.rs
T0_S = 1767225600.0  # 2026-01-01T00:00:00Z
CYCLE_S = 0.050
CYCLES = 200


def sample_expectation():
    """(timestamp s, type, (sysid, compid), fields) in file order."""
    out = [(T0_S - 0.001, "STATUSTEXT", (1, 191), {"text": "rovctl sample tlog"})]
    for k in range(CYCLES):
        t = T0_S + k * CYCLE_S
        out.append((t, "ATTITUDE", (1, 1), {"roll": 0.01 * k, "time_boot_ms": 1000 + 50 * k}))
        out.append((t + 0.001, "RC_CHANNELS_OVERRIDE", (255, 191),
                    {"chan1_raw": 1500 + k, "chan2_raw": 1500, "chan8_raw": 1500, "target_system": 1}))
        if k % 20 == 0:
            out.append((t + 0.002, "HEARTBEAT", (1, 191),
                        {"type": mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                         "autopilot": mavutil.mavlink.MAV_AUTOPILOT_INVALID, "base_mode": 0}))
    return out


def read(path):
    conn = mavutil.mavlink_connection(path, dialect="ardupilotmega", robust_parsing=True)
    msgs = []
    bad = 0
    while True:
        m = conn.recv_match(blocking=False)
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            bad += 1
            continue
        msgs.append(m)
    return msgs, bad


def check_generic(msgs, bad, errors):
    if not msgs:
        errors.append("no messages parsed")
    if bad:
        errors.append(f"{bad} BAD_DATA records (bytes pymavlink could not parse)")
    last = None
    for i, m in enumerate(msgs):
        t = m._timestamp
        if not T_MIN_S <= t <= T_MAX_S:
            errors.append(f"message {i} ({m.get_type()}): timestamp {t} outside 2015..2100")
        if last is not None and t < last:
            errors.append(f"message {i} ({m.get_type()}): timestamp {t} before the previous {last}")
        last = t


def check_sample(msgs, errors):
    expected = sample_expectation()
    if len(msgs) != len(expected):
        errors.append(f"{len(msgs)} messages, expected {len(expected)}")
    for i, (m, (t, mtype, src, fields)) in enumerate(zip(msgs, expected)):
        where = f"message {i}"
        if m.get_type() != mtype:
            errors.append(f"{where}: type {m.get_type()}, expected {mtype}")
            continue
        if abs(m._timestamp - t) > 0.5e-6:  # 1 µs resolution; doubles resolve ~0.24 µs here
            errors.append(f"{where} ({mtype}): timestamp {m._timestamp:.6f}, expected {t:.6f}")
        if (m.get_srcSystem(), m.get_srcComponent()) != src:
            errors.append(f"{where} ({mtype}): from {m.get_srcSystem()}/{m.get_srcComponent()}, expected {src}")
        for name, value in fields.items():
            got = getattr(m, name)
            if isinstance(value, float):
                ok = abs(got - value) <= 1e-6 * max(1.0, abs(value))
            else:
                ok = got == value
            if not ok:
                errors.append(f"{where} ({mtype}): {name} = {got!r}, expected {value!r}")


def write_sample(rovctl, path):
    """Run the write_tlog example into path; True on success."""
    example = os.path.join(os.path.dirname(os.path.abspath(rovctl)), "examples", "write_tlog")
    if os.access(example, os.X_OK):
        cmd = [example, path]
    else:
        cmd = ["cargo", "run", "--quiet", "--release", "--example", "write_tlog", "--", path]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        print(f"test_tlog.py: {' '.join(cmd)} failed:\n{result.stdout}{result.stderr}", file=sys.stderr)
        return False
    return True


def check_file(path, sample):
    msgs, bad = read(path)
    errors = []
    check_generic(msgs, bad, errors)
    if sample:
        check_sample(msgs, errors)

    counts = {}
    for m in msgs:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    summary = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    if errors:
        for e in errors[:20]:
            print("FAIL " + e)
        if len(errors) > 20:
            print(f"... and {len(errors) - 20} more")
        print(f"test_tlog.py: {path}: {len(errors)} problems ({summary})")
        return 1
    span = msgs[-1]._timestamp - msgs[0]._timestamp
    print(f"test_tlog.py: {path}: ok, {len(msgs)} messages over {span:.3f} s ({summary})")
    return 0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", help="a .tlog to check; without it the sample is written and checked")
    ap.add_argument("--sample", action="store_true",
                    help="FILE is the output of examples/write_tlog.rs: check its exact content")
    ap.add_argument("--rovctl", default="target/release/rovctl",
                    help="the rovctl binary; the write_tlog example is looked for next to it")
    args = ap.parse_args()
    if args.file is not None:
        if not os.path.isfile(args.file):
            print(f"test_tlog.py: {args.file}: no such file", file=sys.stderr)
            return 2
        return check_file(args.file, args.sample)
    with tempfile.TemporaryDirectory(prefix="rovctl-tlog-") as tmp:
        path = os.path.join(tmp, "sample.tlog")
        if not write_sample(args.rovctl, path):
            return 1
        return check_file(path, True)


if __name__ == "__main__":
    sys.exit(main())
