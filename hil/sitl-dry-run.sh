#!/usr/bin/env bash
# Dry run of rovctl against a running ArduSub SITL (procedure 1 in hil/README.md).
#
#   hil/sitl-dry-run.sh [--autopilot ADDR] [--monitor ADDR] [--wake ADDR|none] [--depth M] [--turn DEG]
#                       [--timeout S] [--position-timeout S] [--depth-yaw-only] [--config FILE] [--out DIR]
#                       [--excite DOFS] [--fit-args "ARGS"]
#
# Starts `rovctl run` against SITL, arms the vehicle, waits until ArduSub has a horizontal position, commands
# a dive to --depth and a heading change of --turn degrees on the spot through `rovctl goto`, waits until
# ArduSub itself reports depth and heading inside tolerance for 5 s, prints the errors, then stops the daemon
# with SIGTERM and checks that the parameters it changed are back. Exit 0 when the vehicle got there and
# everything was restored, 1 when not, 2 on a set-up problem. Handles a freshly started SITL (port order, position wait).
#
# --autopilot   rovctl's link to SITL, in rovctl's address syntax (default tcpout:127.0.0.1:5760, SITL's
#               SERIAL0; with sim_vehicle.py's MAVProxy in the way use udpin:127.0.0.1:14551)
# --monitor     a second SITL port for this script's own pymavlink view of the vehicle, in pymavlink syntax
#               (default tcp:127.0.0.1:5762, SITL's SERIAL1; with MAVProxy: udpin:127.0.0.1:14550)
# --wake        a fresh SITL opens 5762 only after a client has connected to 5760: if the monitor is refused,
#               connect to this address once first (default: tcp:HOST:PORT of a tcpout: --autopilot)
# --position-timeout  how long to wait for ArduSub's LOCAL_POSITION_NED before the goto (default 180 s; a
#               fresh SITL's EKF uses GPS about 40 s after start)
# --depth-yaw-only    skip that wait: send a depth + yaw goto (x, y ignored) from hil_mav.py instead of
#               `rovctl goto X Y Z YAW` (which always sets x, y and is refused without a horizontal position)
# --excite      once there, fly `rovctl identify --excite --dof DOFS` (identify.toml's plan, e.g.
#               surge,sway,heave,yaw) through the daemon, then fit the model from the recording:
#               OUT/identified.toml and OUT/identify/report.md (procedure 6; hil/sitl-identify.sh)
# --fit-args    extra arguments for that fit, e.g. "--thrusters F --mass-kg M" (word-split)
# Environment: ROVCTL (the binary; default target/release/rovctl, else rovctl on PATH), PYTHON (python3, with
# pymavlink).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
autopilot="tcpout:127.0.0.1:5760"
monitor="tcp:127.0.0.1:5762"
operator_port=14600
depth_m=1.0
turn_deg=90
timeout_s=90
position_timeout_s=180
depth_yaw_only=0
excite=""
fit_args=""
wake="auto"
config="$here/rovctl-sitl.toml"
out="${TMPDIR:-/tmp}/rovctl-sitl-$(date +%Y%m%d-%H%M%S)"

usage() { sed -n '2,28p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
while [[ $# -gt 0 ]]; do
    case "$1" in
        --autopilot) autopilot="$2"; shift 2 ;;
        --monitor) monitor="$2"; shift 2 ;;
        --depth) depth_m="$2"; shift 2 ;;
        --turn) turn_deg="$2"; shift 2 ;;
        --timeout) timeout_s="$2"; shift 2 ;;
        --position-timeout) position_timeout_s="$2"; shift 2 ;;
        --depth-yaw-only) depth_yaw_only=1; shift ;;
        --excite) excite="$2"; shift 2 ;;
        --fit-args) fit_args="$2"; shift 2 ;;
        --wake) wake="$2"; shift 2 ;;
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

if [[ "$wake" == "auto" ]]; then
    wake=""
    [[ "$autopilot" =~ ^tcpout:(.+)$ ]] && wake="tcp:${BASH_REMATCH[1]}"
fi
[[ "$wake" == "none" ]] && wake=""
wake_args=()
[[ -n "$wake" ]] && wake_args=(--wake "$wake")

mkdir -p "$out"
log="$out/rovctl.log"
snap="$out/params-before.json"
state_file="$out/rovctl-state.json"
operator="udpout:127.0.0.1:$operator_port"
mav() { "$python" "$here/hil_mav.py" --link "$monitor" "${wake_args[@]}" "$@"; }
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
            "$rovctl" neutral "${config_args[@]}" --autopilot "$autopilot" --state-file "$state_file" || true
        fi
    fi
    daemon_status=0
    wait "$daemon_pid" 2>/dev/null || daemon_status=$?
    daemon_pid=""
    echo "   rovctl exited with status $daemon_status"
}
heartbeat_pid=""
stop_heartbeat() {
    [[ -n "$heartbeat_pid" ]] || return 0
    kill -TERM "$heartbeat_pid" 2>/dev/null || true
    wait "$heartbeat_pid" 2>/dev/null || true
    heartbeat_pid=""
}
cleanup() {
    local code=$?
    stop_daemon || true
    stop_heartbeat || true
    mav disarm >/dev/null 2>&1 || true
    exit "$code"
}
trap cleanup EXIT
trap 'exit 1' INT TERM

run_args=(run "${config_args[@]}" --autopilot "$autopilot" --operator "udpin:127.0.0.1:$operator_port"
          --state-file "$state_file" --telemetry-dir "$out/telemetry")
echo "-- starting: $rovctl ${run_args[*]}"
"$rovctl" "${run_args[@]}" >"$log" 2>&1 &
daemon_pid=$!

# A ground station's heartbeat on the operator endpoint for the whole run: without one, rovctl counts its
# operator lost 5 s after the goto (failsafe.operator_timeout_s) and goes neutral 30 s later.
"$python" "$here/hil_mav.py" --link "$operator" operator-heartbeat &
heartbeat_pid=$!

if ! mav wait-component 191 30; then
    echo "!! rovctl's heartbeat did not reach the autopilot; last lines of $log:" >&2
    tail -n 20 "$log" >&2
    exit 2
fi
sleep 3 # start-up: parameters saved and set, streams requested, deadman checked
kill -0 "$daemon_pid" 2>/dev/null || { echo "!! rovctl exited during start-up:" >&2; tail -n 20 "$log" >&2; exit 2; }

if [[ $depth_yaw_only -eq 0 ]]; then
    # rovctl goto always sets x and y, which rovctl refuses ("no horizontal position") until ArduSub sends
    # LOCAL_POSITION_NED: on a fresh SITL ~40 s after start, when its EKF starts using GPS.
    echo "-- waiting (at most $position_timeout_s s) for ArduSub's horizontal position (LOCAL_POSITION_NED)"
    xyz="$(mav wait-position "$position_timeout_s")" || { echo "!! no horizontal position from ArduSub" >&2; exit 2; }
    read -r x_m y_m _ <<<"$xyz"
fi

echo "-- arming (MANUAL mode)"
mav arm || { echo "!! arming failed" >&2; exit 2; }

heading0="$(mav heading)"
yaw_deg="$("$python" -c "print(round(($heading0 + $turn_deg) % 360, 1))")"
if [[ $depth_yaw_only -eq 1 ]]; then
    echo "-- heading now $heading0 deg: commanding depth $depth_m m, heading $yaw_deg deg (x, y ignored)"
    "$python" "$here/hil_mav.py" --link "$operator" operator-goto "$depth_m" "$yaw_deg" \
        || { echo "!! the depth + yaw goto was refused or not answered" >&2; exit 1; }
else
    echo "-- at N $x_m E $y_m, heading $heading0 deg: commanding depth $depth_m m, heading $yaw_deg deg"
    # rovctl itself gets LOCAL_POSITION_NED on its own link a little later: retry a refusal for up to 20 s.
    goto_ok=0
    for attempt in $(seq 1 10); do
        if answer="$("$rovctl" goto "$x_m" "$y_m" "$depth_m" "$yaw_deg" --frame local --connect "$operator" 2>&1)"; then
            echo "   $answer"; goto_ok=1; break
        fi
        echo "   attempt $attempt: $answer"
        sleep 2
    done
    [[ $goto_ok -eq 1 ]] || { echo "!! rovctl goto was refused or failed" >&2; exit 1; }
fi

reached=0
mav track "$depth_m" "$yaw_deg" --timeout "$timeout_s" --settle 5 --depth-tol 0.15 --yaw-tol 5 || reached=$?

excited=0
if [[ $reached -eq 0 && -n "$excite" ]]; then
    echo "-- exciting $excite through the daemon: rovctl identify --excite (Ctrl-C holds at once)"
    # The daemon answers one operator peer, the last one heard: identify keeps the ground-station
    # heartbeat going itself, so this script's own heartbeat stops first.
    stop_heartbeat
    "$rovctl" identify --excite --dof "$excite" --connect "$operator" || excited=$?
fi

"$rovctl" release --connect "$operator" || true
mav disarm || true
stop_daemon
stop_heartbeat

restored=0
mav check-restored "$snap" || restored=$?

if [[ $reached -eq 0 && -n "$excite" ]]; then
    if [[ $excited -ne 0 ]]; then
        echo "== FAIL: the excitation stopped early (status $excited); nothing fitted"
        exit 1
    fi
    echo "-- fitting the model to $out/telemetry/rovctl.csv (prior: the config's vehicle file)"
    # shellcheck disable=SC2086 # --fit-args is a list of words
    "$rovctl" identify --from "$out/telemetry/rovctl.csv" --dof "$excite" $fit_args \
        --out "$out/identified.toml" --report "$out/identify" || { echo "== FAIL: rovctl identify" >&2; exit 1; }
fi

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
