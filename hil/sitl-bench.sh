#!/usr/bin/env bash
# SITL bench (procedure 5 in hil/README.md): rovctl's PID and MPC against ArduSub's own GUIDED mode on a
# running ArduSub SITL, judged from ArduSub's telemetry on a second link; prints a table side by side.
#
#   hil/sitl-bench.sh [--only pid,mpc,guided] [--json FILE] [--hold 60] [--window 40] [--step-hold 30]
#                     [--depth 1.5] [--step-depth 1.0] [--step-yaw 90] [--autopilot tcpout:127.0.0.1:5760]
#                     [--monitor tcp:127.0.0.1:5762] [--config FILE] [--out DIR] [--keep]
#
# Starts and stops rovctl itself (SIGTERM; parameters checked afterwards); leaves SITL running. With no SITL
# listening it prints "SITL not running at ...; skipped" and exits 0. `hil/sitl_bench.py --help` has the
# details. Environment: ROVCTL (default target/release/rovctl), PYTHON (python3, with pymavlink).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="${PYTHON:-python3}"
"$python" -c "import pymavlink" 2>/dev/null || { echo "sitl-bench.sh: needs pymavlink (pip install pymavlink; or PYTHON=...)" >&2; exit 2; }
# exec: SIGINT/SIGTERM go straight to the Python side, which stops rovctl and disarms on the way out.
exec "$python" "$here/sitl_bench.py" "$@"
