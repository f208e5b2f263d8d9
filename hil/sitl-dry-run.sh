#!/usr/bin/env bash
# Dry run of rovctl against a running ArduSub SITL (procedure 1 in hil/README.md).
#
#   hil/sitl-dry-run.sh [--autopilot ADDR] [--monitor ADDR] [--depth M] [--turn DEG] [--timeout S]
#                       [--config FILE] [--out DIR]
#
# Starts `rovctl run` against SITL, arms the vehicle, commands a dive to --depth and a heading change of
# --turn degrees through `rovctl goto`, waits until ArduSub itself reports depth and heading inside
# tolerance for 5 s, prints the errors, then stops the daemon with SIGTERM and checks that the parameters it
# changed are back. Exit 0 when the vehicle got there and everything was restored, 1 when not, 2 on a set-up
# problem.
#
# --autopilot   rovctl's link to SITL, in rovctl's address syntax (default tcpout:127.0.0.1:5760, SITL's
#               SERIAL0; with sim_vehicle.py's MAVProxy in the way use udpin:127.0.0.1:14551)
# --monitor     a second SITL port for this script's own pymavlink view of the vehicle, in pymavlink syntax
#               (default tcp:127.0.0.1:5762, SITL's SERIAL1; with MAVProxy: udpin:127.0.0.1:14550)
# Environment: ROVCTL (the binary; default target/release/rovctl, else rovctl on PATH), PYTHON (python3).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
autopilot="tcpout:127.0.0.1:5760"
monitor="tcp:127.0.0.1:5762"
operator_port=14600
depth_m=1.0
turn_deg=90
timeout_s=90
config=""
out="${TMPDIR:-/tmp}/rovctl-sitl-$(date +%Y%m%d-%H%M%S)"

usage() { sed -n '2,20p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
while [[ $# -gt 0 ]]; do
    case "$1" in
        --autopilot) autopilot="$2"; shift 2 ;;
        --monitor) monitor="$2"; shift 2 ;;
        --depth) depth_m="$2"; shift 2 ;;
        --turn) turn_deg="$2"; shift 2 ;;
        --timeout) timeout_s="$2"; shift 2 ;;
        --config) config="$2"; shift 2 ;;
        --out) out="$2"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "sitl-dry-run.sh: unknown argument $1" >&2; usage >&2; exit 2 ;;
    esac
done

python="${PYTHON:-python3}"
rovctl="${ROVCTL:-}"
if [[ -z "$rovctl" ]]; then
    if [[ -x "$here/../target/release/rovctl" ]]; then
        rovctl="$here/../target/release/rovctl"
    else
        rovctl="$(command -v rovctl || true)"
    fi
fi
[[ -x "$rovctl" ]] || { echo "sitl-dry-run.sh: no rovctl binary (build with cargo build --release or set ROVCTL)" >&2; exit 2; }
"$python" -c "import pymavlink" 2>/dev/null || { echo "sitl-dry-run.sh: needs pymavlink (pip install pymavlink)" >&2; exit 2; }

mkdir -p "$out"
log="$out/rovctl.log"
snap="$out/params-before.json"
mav() { "$python" "$here/hil_mav.py" --link "$monitor" "$@"; }
config_args=()
[[ -n "$config" ]] && config_args=(--config "$config")

echo "== rovctl SITL dry run: autopilot $autopilot, monitor $monitor, output in $out"

echo "-- saving the autopilot's output parameters before rovctl touches them"
mav snapshot "$snap" || exit 2

daemon_pid=""
stop_daemon() {
    [[ -n "$daemon_pid" ]] || return 0
    if kill -0 "$daemon_pid" 2>/dev/null; then
        echo "-- stopping rovctl with SIGTERM (neutral, then parameter restore)"
        kill -TERM "$daemon_pid" 2>/dev/null || true
        for _ in $(seq 1 250); do
            kill -0 "$daemon_pid" 2>/dev/null || break
            sleep 0.1
        done
        if kill -0 "$daemon_pid" 2>/dev/null; then
            echo "!! rovctl did not exit within 25 s of SIGTERM: SIGKILL, then rovctl neutral"
            kill -KILL "$daemon_pid" 2>/dev/null || true
            "$rovctl" neutral "${config_args[@]}" --autopilot "$autopilot" || true
        fi
    fi
    daemon_status=0
    wait "$daemon_pid" 2>/dev/null || daemon_status=$?
    daemon_pid=""
    echo "   rovctl exited with status $daemon_status"
}
cleanup() {
    local code=$?
    stop_daemon || true
    mav disarm >/dev/null 2>&1 || true
    exit "$code"
}
trap cleanup EXIT
trap 'exit 1' INT TERM

echo "-- starting: $rovctl run ${config_args[*]} --autopilot $autopilot --operator udpin:127.0.0.1:$operator_port"
"$rovctl" run "${config_args[@]}" --autopilot "$autopilot" --operator "udpin:127.0.0.1:$operator_port" \
    >"$log" 2>&1 &
daemon_pid=$!

if ! mav wait-component 191 30; then
    echo "!! rovctl's heartbeat did not reach the autopilot; last lines of $log:" >&2
    tail -n 20 "$log" >&2
    exit 2
fi
sleep 3 # start-up: parameters saved and set, streams requested, deadman checked
kill -0 "$daemon_pid" 2>/dev/null || { echo "!! rovctl exited during start-up:" >&2; tail -n 20 "$log" >&2; exit 2; }

echo "-- arming (MANUAL mode)"
mav arm || { echo "!! arming failed" >&2; exit 2; }

heading0="$(mav heading)"
yaw_deg="$("$python" -c "print(round(($heading0 + $turn_deg) % 360, 1))")"
echo "-- heading now $heading0 deg: commanding depth $depth_m m, heading $yaw_deg deg"
"$rovctl" goto 0 0 "$depth_m" "$yaw_deg" --frame local --connect "udpout:127.0.0.1:$operator_port" \
    || { echo "!! rovctl goto was refused or failed" >&2; exit 1; }

reached=0
mav track "$depth_m" "$yaw_deg" --timeout "$timeout_s" --settle 5 --depth-tol 0.15 --yaw-tol 5 || reached=$?

"$rovctl" release --connect "udpout:127.0.0.1:$operator_port" || true
mav disarm || true
stop_daemon

restored=0
mav check-restored "$snap" || restored=$?

echo "== daemon log: $log"
if [[ $reached -ne 0 ]]; then
    echo "== FAIL: the vehicle did not reach depth $depth_m m and heading $yaw_deg deg"
    exit 1
fi
if [[ $restored -ne 0 || ${daemon_status:-1} -ne 0 ]]; then
    echo "== FAIL: reached, but the shutdown did not restore everything (daemon status ${daemon_status:-?})"
    exit 1
fi
echo "== PASS: reached depth and heading, rovctl stopped cleanly, parameters restored"
