#!/usr/bin/env bash
# Run tools/systemd_check.sh under a real systemd on a machine whose PID 1 is not systemd
# (a CI box, a container host): boot this machine's own OS tree in a systemd-nspawn
# container (--volatile=yes: a tmpfs root with the host's /usr; systemd is PID 1 in it),
# bind the checkout and a venv made with the system Python, and run the check inside
# with nsenter. Needs root and the systemd-container package. Not run by CI.
#
#   sudo tools/systemd_nspawn.sh            # transcript on stdout
set -eu
REPO=${REPO:-$(cd "$(dirname "$0")/.." && pwd)}
VENV=${VENV:-/opt/uwb-carto/venv}
LOG=${LOG:-/run/uwb-nspawn.log}
if [ ! -x "$VENV/bin/python" ]; then
  # The container sees only the host's /usr: the venv must use /usr/bin/python3.
  /usr/bin/python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q -e "$REPO[edge]"
fi
systemd-nspawn --keep-unit --register=no --volatile=yes -D / --bind-ro="$REPO" \
  --bind-ro="$VENV" --machine=uwb-check --boot systemd.firstboot=off > "$LOG" 2>&1 &
NSPID=$!
trap 'kill "$NSPID" 2>/dev/null || true' EXIT
LEADER=""
for _ in $(seq 100); do
  LEADER=$(pgrep -P "$NSPID" | head -1 || true)
  if [ -n "$LEADER" ]; then
    state=$(nsenter -t "$LEADER" -a -- systemctl is-system-running 2>/dev/null || true)
    case "$state" in running|degraded) break ;; esac
  fi
  sleep 0.3
done
[ -n "$LEADER" ] || { echo "the container did not boot; see $LOG" >&2; exit 1; }
nsenter -t "$LEADER" -a -- env REPO="$REPO" PY="$VENV/bin/python" WORK=/run/uwb-check \
  /bin/bash "$REPO/tools/systemd_check.sh"
