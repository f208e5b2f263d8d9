#!/usr/bin/env bash
# Model identification on a running ArduSub SITL (procedure 6 in hil/README.md): the dry run to 1.5 m with
# no turn, then `rovctl identify --excite` flies identify.toml's plan through the daemon (surge, sway, heave,
# yaw, one at a time, 216 s) and `rovctl identify` fits the recording into OUT/identified.toml, with the
# report and hold-out plots in OUT/identify/. Without a payload run the thrust effectiveness keeps the
# prior (1) and the masses, dampings and W - B come out per unit of it, which is what the controllers need.
#
#   hil/sitl-identify.sh [--dofs surge,sway,heave,yaw] [any hil/sitl-dry-run.sh option]
#
# With no SITL listening it stops at the parameter snapshot with a set-up error (exit 2), like the dry run.
# On SITL the fit is refused without a payload run (hil/README.md, procedure 6): rerun
# `rovctl identify --from OUT/telemetry/rovctl.csv --mass-kg M` to see the figures per table newton.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
dofs="surge,sway,heave,yaw"
args=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --dofs) dofs="$2"; shift 2 ;;
        *) args+=("$1"); shift ;;
    esac
done
exec "$here/sitl-dry-run.sh" --depth 1.5 --turn 0 --timeout 120 --excite "$dofs" "${args[@]}"
