#!/usr/bin/env bash
# Exercise hil_mav.py against hil/selftest/fake_ardusub.py (no ArduSub needed): snapshot, track, bench sweep
# with scripted answers, sweeps that must fail (wrong thruster, wrong output), restore. About a minute. Exit 0 = all good.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="${PYTHON:-python3}"
port="${PORT:-57860}"
tmp="$(mktemp -d)"
fake_pid=""
stop_fake() { [[ -z "$fake_pid" ]] || { kill "$fake_pid" 2>/dev/null || true; wait "$fake_pid" 2>/dev/null || true; fake_pid=""; }; }
trap 'stop_fake; [[ -n "${KEEP:-}" ]] || rm -rf "$tmp"; echo "logs: $tmp"' EXIT
start_fake() { "$python" "$here/fake_ardusub.py" "$port" "$@" & fake_pid=$!; sleep 1; }
mav() { "$python" "$here/../hil_mav.py" --link "tcp:127.0.0.1:$port" "$@"; }
fail() { echo "selftest: FAIL: $*" >&2; exit 1; }

start_fake
mav snapshot "$tmp/before.json" >/dev/null || fail "snapshot"
mav track 1.0 90 --timeout 10 --settle 1 >/dev/null || fail "track to the fake's pose"
if mav track 2.0 90 --timeout 3 --settle 1 >/dev/null; then fail "track to a pose the fake never reaches"; fi

# a clean sweep of outputs 1 and 2: answers = arm, then per output: Enter, thruster number, direction
printf 'arm\n\n1\ny\n\n2\ny\n' >"$tmp/answers"
mav bench --outputs 1,2 --step 50 --max-delta 100 --hold 0.3 --state "$tmp/bench.json" <"$tmp/answers" \
    >"$tmp/bench.log" || { cat "$tmp/bench.log"; fail "clean sweep"; }
mav check-restored "$tmp/before.json" >/dev/null || fail "parameters after the clean sweep"

# a swapped ESC lead: SERVO_OUTPUT_RAW is right, but the operator sees thruster 6 turn for output 5
printf 'arm\n\n6\ny\n' >"$tmp/answers"
if mav bench --outputs 5 --step 50 --max-delta 50 --hold 0.3 --state "$tmp/bench3.json" <"$tmp/answers" \
    >"$tmp/bench3.log"; then
    cat "$tmp/bench3.log"; fail "wrong thruster reported by the operator not failed"
fi
mav check-restored "$tmp/before.json" >/dev/null || fail "parameters after the wrong-thruster sweep"

# the autopilot drives output 4 when 3 is commanded: the sweep of output 3 must see it and fail
stop_fake
start_fake --swap 3,4
printf 'arm\n\n3\ny\n' >"$tmp/answers"
if mav bench --outputs 3 --step 50 --max-delta 50 --hold 0.3 --state "$tmp/bench2.json" <"$tmp/answers" \
    >"$tmp/bench2.log"; then
    cat "$tmp/bench2.log"; fail "swapped outputs not detected"
fi
grep -q MISMATCH "$tmp/bench2.log" || fail "no MISMATCH line for swapped outputs"
mav check-restored "$tmp/before.json" >/dev/null || fail "parameters after the failed sweep"
echo "selftest: hil_mav.py ok (snapshot, track, bench sweep, mismatch detection, restore)"
