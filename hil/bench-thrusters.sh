#!/usr/bin/env bash
# Props-off bench sweep of the eight thrusters on the real vehicle (procedure 2 in hil/README.md).
#
#   hil/bench-thrusters.sh --link ADDR [--max-delta US] [--step US] [--hold S] [--outputs 1,2,...]
#
# --link      the autopilot, in pymavlink syntax: /dev/ttyACM0 (Pixhawk on USB, --baud 115200 implied),
#             udpin:0.0.0.0:14551 (a BlueOS router endpoint you created for this), tcp:HOST:PORT.
# --max-delta largest |PWM - 1500| of the sweep, default 100 us, at most 200 us.
# --step      PWM step, default 25 us; --hold seconds per step, default 1.5.
# --outputs   which outputs to sweep, default all eight, in order.
#
# What it does: refuses to start unless you type the confirmation phrase; refuses while the rovctl service
# runs; saves SERVO1..8_FUNCTION/_TRIM to a state file; sets the outputs to Script1..8 and checks that all
# read 1500 in SERVO_OUTPUT_RAW (the deadman script is alive); asks before arming; then for each output in
# turn steps +25, +50, ... up to +max-delta and back through the negative steps, each step held and checked
# in SERVO_OUTPUT_RAW (only that output moves), and asks which thruster turned and whether the direction was
# right. On the way out (also on Ctrl-C or any error) it stops sending, so the deadman script returns every
# output to 1500 within 0.25 s, disarms, and restores and confirms the saved parameters. If it is killed
# outright, the outputs still go neutral (deadman) and `hil/hil_mav.py --link ADDR restore STATE_FILE` puts
# the parameters back.
#
# Needs: python3 with pymavlink, the deadman script installed and SCR_ENABLE = 1 (procedure 3). A future
# `rovctl thruster-test` subcommand would replace hil_mav.py's sweep; until then this script impersonates
# rovctl's override sender (GCS system id, component 191), so rovctl itself must not run at the same time.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="${PYTHON:-python3}"
phrase="PROPELLERS ARE OFF"
link=""
max_delta=100
pass=()
usage() { sed -n '2,27p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
while [[ $# -gt 0 ]]; do
    case "$1" in
        --link) link="$2"; shift 2 ;;
        --max-delta) max_delta="$2"; pass+=("$1" "$2"); shift 2 ;;
        --step|--hold|--outputs) pass+=("$1" "$2"); shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "bench-thrusters.sh: unknown argument $1" >&2; usage >&2; exit 2 ;;
    esac
done
[[ -n "$link" ]] || { echo "bench-thrusters.sh: --link ADDR is required" >&2; usage >&2; exit 2; }
"$python" -c "import pymavlink" 2>/dev/null || { echo "bench-thrusters.sh: needs pymavlink (pip install pymavlink)" >&2; exit 2; }

if command -v systemctl >/dev/null 2>&1 && systemctl is-active --quiet rovctl 2>/dev/null; then
    echo "bench-thrusters.sh: the rovctl service is running; stop it first (systemctl stop rovctl)" >&2
    exit 2
fi

cat <<EOF
================================================================================
 PROPS-OFF THRUSTER BENCH TEST
 This arms the vehicle and spins each thruster in turn (up to $max_delta us from neutral).
 - Every propeller is removed: the sweep spins the motors, and a propeller left on cuts.
 - Hands, cables and tools are clear of every thruster.
 - The vehicle is on a stand; the battery or bench supply can be cut at once.
 Type the phrase exactly to go on:  $phrase
================================================================================
EOF
read -r -p "> " answer || answer=""
if [[ "$answer" != "$phrase" ]]; then
    echo "bench-thrusters.sh: confirmation not given; nothing was changed."
    exit 1
fi

state="${TMPDIR:-/tmp}/rovctl-bench-params-$(date +%Y%m%d-%H%M%S).json"
exec "$python" "$here/hil_mav.py" --link "$link" bench --state "$state" "${pass[@]}"
