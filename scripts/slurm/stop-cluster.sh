#!/usr/bin/env bash
# Stop the daemons scripts/slurm/start-cluster.sh started (the pids in $E2E_SLURM_DIR/started), newest first,
# and nothing else: a daemon whose pid now belongs to another program is left alone. Keeps the folder (logs).
set -uo pipefail

DIR=${E2E_SLURM_DIR:-/tmp/e2e-scale-slurm}
if [ "$(id -u)" -eq 0 ]; then SUDO=(); else SUDO=(sudo); fi
if [ ! -s "$DIR/started" ]; then
  echo "stop-cluster: nothing started from $DIR"
  exit 0
fi

ours() { # ours NAME PID: the pid is alive and still runs that program
  [ -r "/proc/$2/comm" ] && [ "$(cat "/proc/$2/comm")" = "$1" ]
}

status=0
tac "$DIR/started" | while read -r name pid; do
  [ -n "$name" ] || continue
  if ! ours "$name" "$pid"; then
    echo "stop-cluster: $name ($pid) is not running"
    continue
  fi
  "${SUDO[@]}" kill -TERM "$pid"
  for _ in $(seq 1 60); do
    ours "$name" "$pid" || break
    sleep 0.25
  done
  if ours "$name" "$pid"; then
    echo "stop-cluster: $name ($pid) ignored SIGTERM for 15 s; SIGKILL"
    "${SUDO[@]}" kill -KILL "$pid"
  fi
  echo "stop-cluster: stopped $name ($pid)"
done
: | "${SUDO[@]}" tee "$DIR/started" >/dev/null
exit $status
