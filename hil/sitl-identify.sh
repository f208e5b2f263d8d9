#!/usr/bin/env bash
# Model identification on a running ArduSub SITL (procedure 6 in hil/README.md): the dry run to 1.5 m with
# no turn, then `rovctl identify --excite` flies identify.toml's plan through the daemon (surge, sway, heave,
# yaw, one at a time, 216 s) and `rovctl identify` fits the recording into OUT/identified.toml, with the
# report and hold-out plots in OUT/identify/. SITL cannot carry the payload that measures the thrust
# effectiveness, but its source fixes it: the fit uses hil/sitl/thrusters.toml (SITL's thrust curve as the
# table, the horizontal thrusters' sqrt(2)) and hil/sitl/identify.toml (the fit's thruster lag 0.05 s), and
# --mass-kg 10 (SITL's vehicle is 10.5 kg without added mass, so M = m and the fit's few-% scatter about
# 10.5 would read as a negative added mass; 10 leaves room).
#
#   hil/sitl-identify.sh [--dofs surge,sway,heave,yaw] [--fit-args "ARGS"] [any hil/sitl-dry-run.sh option]
#
# With no SITL listening it stops at the parameter snapshot with a set-up error (exit 2), like the dry run.
# --fit-args replaces the SITL fit arguments above (e.g. "--mass-kg 1" with the shipped thrusters to see
# the figures per table newton).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
dofs="surge,sway,heave,yaw"
fit_args="--thrusters $here/sitl/thrusters.toml --config $here/sitl/identify.toml --mass-kg 10"
args=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --dofs) dofs="$2"; shift 2 ;;
        --fit-args) fit_args="$2"; shift 2 ;;
        *) args+=("$1"); shift ;;
    esac
done
exec "$here/sitl-dry-run.sh" --depth 1.5 --turn 0 --timeout 120 --excite "$dofs" --fit-args "$fit_args" "${args[@]}"
