#!/usr/bin/env bash
# Check systemd/rovctl.service with `systemd-analyze verify`.
#
# verify insists that every Exec*= binary exists, and the unit names the installed path
# /usr/local/bin/rovctl. So the unit is copied into a temporary directory with that path replaced by a real
# binary: the first argument, else target/release/rovctl when it has been built, else /bin/true.
#
#   systemd/verify.sh [BINARY]
#
# Exits 0 with a message when systemd-analyze is not installed (CI images without systemd), 1 when verify
# reports anything.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
unit="$here/rovctl.service"
installed=/usr/local/bin/rovctl

if ! command -v systemd-analyze >/dev/null 2>&1; then
    echo "systemd/verify.sh: systemd-analyze not found, skipping the unit check"
    exit 0
fi

binary="${1:-}"
if [[ -z "$binary" ]]; then
    if [[ -x "$here/../target/release/rovctl" ]]; then
        binary="$(cd "$here/../target/release" && pwd)/rovctl"
    else
        binary=/bin/true
    fi
fi
if [[ ! -x "$binary" ]]; then
    echo "systemd/verify.sh: $binary is not an executable" >&2
    exit 2
fi
# systemd wants an absolute path
if [[ "$binary" != /* ]]; then
    binary="$(cd "$(dirname "$binary")" && pwd)/$(basename "$binary")"
fi

grep -q "^ExecStart=$installed run " "$unit" || { echo "systemd/verify.sh: ExecStart does not run $installed" >&2; exit 1; }
grep -q "^ExecStopPost=$installed neutral " "$unit" || { echo "systemd/verify.sh: ExecStopPost does not run '$installed neutral'" >&2; exit 1; }

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
sed "s|$installed|$binary|g" "$unit" >"$tmp/rovctl.service"

# verify prints its findings on stderr and may exit 0 for warnings: any output is a failure.
if ! out="$(systemd-analyze verify "$tmp/rovctl.service" 2>&1)"; then
    printf '%s\n' "$out" >&2
    echo "systemd/verify.sh: systemd-analyze verify failed" >&2
    exit 1
fi
# Lines about other units on this host (e.g. a distribution's own broken units) are not ours.
ours="$(printf '%s\n' "$out" | grep -F "rovctl.service" || true)"
if [[ -n "$ours" ]]; then
    printf '%s\n' "$ours" >&2
    echo "systemd/verify.sh: systemd-analyze verify reported problems" >&2
    exit 1
fi
echo "systemd/verify.sh: rovctl.service verified (ExecStart binary: $binary)"
