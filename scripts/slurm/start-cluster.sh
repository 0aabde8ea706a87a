#!/usr/bin/env bash
# A real single-node SLURM cluster with accounting, for CI and for trying `launcher=slurm` on one machine.
#
#   scripts/slurm/start-cluster.sh            # installs what is missing, starts, waits until it answers
#   source "${E2E_SLURM_DIR:-/tmp/e2e-scale-slurm}/env.sh"   # SLURM_CONF for sbatch, sinfo, sacct, submitit
#   scripts/slurm/stop-cluster.sh             # stops the daemons this script started, nothing else
#
# Everything lives in one private folder ($E2E_SLURM_DIR): slurm.conf, slurmdbd.conf, a MariaDB data
# folder, spool, logs, pid files and the list of daemons started. Daemons: munged (own socket), mariadbd
# (own data folder and port), slurmdbd, slurmctld, slurmd, all on ports of their own, so a system SLURM or
# MariaDB on the machine is left alone. Accounting (slurmdbd) is what lets submitit learn that a job died
# hard (SIGKILL, OOM, time-out) instead of waiting forever. No cgroups needed: proctrack/linuxproc,
# task/none. Runs as root, or through sudo when not root.
set -euo pipefail

DIR=${E2E_SLURM_DIR:-/tmp/e2e-scale-slurm}
PORT_BASE=${E2E_SLURM_PORT_BASE:-16817}   # slurmctld, slurmd, slurmdbd: this and the next two [port]
DB_PORT=${E2E_SLURM_DB_PORT:-13306}       # the private MariaDB [port]
WAIT_S=${E2E_SLURM_WAIT_S:-90}            # longest wait for each daemon to answer [s]
CLUSTER=e2e

if [ "$(id -u)" -eq 0 ]; then SUDO=(); else SUDO=(sudo); fi
as_user() { # as_user USER CMD...: run a daemon as a service account
  local user=$1
  shift
  if [ "$(id -u)" -eq 0 ]; then runuser -u "$user" -- "$@"; else sudo -u "$user" "$@"; fi
}
say() { echo "start-cluster: $*"; }
die() {
  echo "start-cluster: error: $*" >&2
  exit 1
}
alive() { [ -f "$1" ] && "${SUDO[@]}" kill -0 "$(cat "$1")" 2>/dev/null; }
wait_for() { # wait_for WHAT CMD...: retry CMD until it succeeds or WAIT_S passes
  local what=$1 t0=$SECONDS
  shift
  until "$@" >/dev/null 2>&1; do
    if ((SECONDS - t0 > WAIT_S)); then die "$what did not answer in ${WAIT_S} s; logs: $DIR/log/"; fi
    sleep 0.5
  done
}

t_start=$SECONDS
export SLURM_CONF=$DIR/etc/slurm.conf

if [ -f "$DIR/started" ] && alive "$DIR/run/slurmctld.pid" && alive "$DIR/run/slurmd.pid" &&
  sinfo -h >/dev/null 2>&1; then
  say "already running ($DIR); source $DIR/env.sh"
  exit 0
fi

# --- packages -------------------------------------------------------------------------------------------
need=()
command -v slurmctld >/dev/null || need+=(slurm-wlm)
command -v munged >/dev/null || need+=(munge)
command -v slurmdbd >/dev/null || need+=(slurmdbd)
command -v mariadbd >/dev/null || need+=(mariadb-server)
if ((${#need[@]})); then
  say "installing ${need[*]}"
  t0=$SECONDS
  export DEBIAN_FRONTEND=noninteractive
  if ! "${SUDO[@]}" apt-get install -y -q --no-install-recommends "${need[@]}" >/dev/null; then
    "${SUDO[@]}" apt-get update -q >/dev/null
    "${SUDO[@]}" apt-get install -y -q --no-install-recommends "${need[@]}" >/dev/null
  fi
  say "installed in $((SECONDS - t0)) s"
fi
[ -f /etc/munge/munge.key ] || die "/etc/munge/munge.key is missing (the munge package creates it: reinstall munge)"

# --- private folder and configuration ---------------------------------------------------------------------
"${SUDO[@]}" mkdir -p "$DIR"/{etc,log,run,spool/ctld,spool/d,munge,mysql}
"${SUDO[@]}" chmod 755 "$DIR"
"${SUDO[@]}" chown munge:munge "$DIR/munge"
"${SUDO[@]}" chmod 755 "$DIR/munge" # clients reach the socket; munged checks this
"${SUDO[@]}" chmod 1777 "$DIR/log" # every daemon user writes its log here (sticky: munged insists)
: | "${SUDO[@]}" tee "$DIR/started" >/dev/null
"${SUDO[@]}" chmod 644 "$DIR/started"
record() { # record NAME PIDFILE: what stop-cluster.sh stops (name and pid, checked against /proc there)
  echo "$1 $("${SUDO[@]}" cat "$2")" | "${SUDO[@]}" tee -a "$DIR/started" >/dev/null
}

host=$(hostname -s)
# the node as slurmd sees it (CPUs, sockets, cores, RealMemory): claiming more memory drains the node
node=$(slurmd -C | head -n1)
case $node in NodeName=*) ;; *) die "slurmd -C printed no node line: $node" ;; esac
db_pass=$(head -c 12 /dev/urandom | od -An -tx1 | tr -d ' \n')
socket=$DIR/munge/munge.socket.2

"${SUDO[@]}" tee "$DIR/etc/slurm.conf" >/dev/null <<EOF
# Written by scripts/slurm/start-cluster.sh: a single-node cluster for tests. Do not edit; rerun the script.
ClusterName=$CLUSTER
SlurmctldHost=$host
SlurmUser=root
SlurmctldPort=$PORT_BASE
SlurmdPort=$((PORT_BASE + 1))
AuthType=auth/munge
AuthInfo=socket=$socket
CredType=cred/munge
StateSaveLocation=$DIR/spool/ctld
SlurmdSpoolDir=$DIR/spool/d
SlurmctldPidFile=$DIR/run/slurmctld.pid
SlurmdPidFile=$DIR/run/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
# no cgroups in containers and CI machines
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
# accounting: sacct is how submitit learns a job's final state (Pass: the munged socket for slurmdbd)
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$((PORT_BASE + 2))
AccountingStoragePass=$socket
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
MailProg=/bin/true
# quick kills and requeues: a test cluster has nothing to drain
KillWait=5
MinJobAge=30
InactiveLimit=0
SlurmdTimeout=60
$node State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF

"${SUDO[@]}" tee "$DIR/etc/slurmdbd.conf" >/dev/null <<EOF
# Written by scripts/slurm/start-cluster.sh.
AuthType=auth/munge
AuthInfo=socket=$socket
DbdHost=localhost
DbdPort=$((PORT_BASE + 2))
SlurmUser=root
LogFile=$DIR/log/slurmdbd.log
PidFile=$DIR/run/slurmdbd.pid
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$DB_PORT
StorageUser=slurm
StoragePass=$db_pass
StorageLoc=slurm_acct_db
EOF
"${SUDO[@]}" chmod 600 "$DIR/etc/slurmdbd.conf" # slurmdbd refuses a readable password file
echo "export SLURM_CONF=$SLURM_CONF" | "${SUDO[@]}" tee "$DIR/env.sh" >/dev/null

# --- daemons ----------------------------------------------------------------------------------------------
t_daemons=$SECONDS
as_user munge munged --socket="$socket" --pid-file="$DIR/munge/munged.pid" \
  --log-file="$DIR/log/munged.log" --seed-file="$DIR/munge/munged.seed"
record munged "$DIR/munge/munged.pid"
wait_for munged bash -c "munge -S '$socket' -n | unmunge -S '$socket'"

# MariaDB on a fresh private data folder, TCP on 127.0.0.1 only
"${SUDO[@]}" rm -rf "$DIR/mysql" && "${SUDO[@]}" mkdir -p "$DIR/mysql/data"
"${SUDO[@]}" chown -R mysql:mysql "$DIR/mysql"
"${SUDO[@]}" mariadb-install-db --user=mysql --datadir="$DIR/mysql/data" --auth-root-authentication-method=socket \
  --skip-test-db >"$DIR/log/mariadb-install.log" 2>&1 || die "mariadb-install-db failed: $DIR/log/mariadb-install.log"
"${SUDO[@]}" bash -c "mariadbd --no-defaults --user=mysql --datadir='$DIR/mysql/data' --socket='$DIR/mysql/mysqld.sock' \
  --pid-file='$DIR/mysql/mysqld.pid' --port=$DB_PORT --bind-address=127.0.0.1 --log-error='$DIR/log/mariadb.log' \
  --innodb-buffer-pool-size=128M --innodb-lock-wait-timeout=900 >/dev/null 2>&1 &"
wait_for mariadb "${SUDO[@]}" test -f "$DIR/mysql/mysqld.pid"
record mariadbd "$DIR/mysql/mysqld.pid"
wait_for mariadb "${SUDO[@]}" mariadb --no-defaults -S "$DIR/mysql/mysqld.sock" -u root -e "SELECT 1"
"${SUDO[@]}" mariadb --no-defaults -S "$DIR/mysql/mysqld.sock" -u root -e "
  CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY '$db_pass';
  CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY '$db_pass';
  GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';
  GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost';"

"${SUDO[@]}" env SLURM_CONF="$SLURM_CONF" slurmdbd
wait_for slurmdbd "${SUDO[@]}" test -f "$DIR/run/slurmdbd.pid"
record slurmdbd "$DIR/run/slurmdbd.pid"
wait_for slurmdbd sacctmgr -i list cluster
sacctmgr -i -Q add cluster "$CLUSTER" >/dev/null 2>&1 || true # slurmctld also registers it; either wins

"${SUDO[@]}" env SLURM_CONF="$SLURM_CONF" slurmctld -c # -c: a fresh controller, no jobs left from before
wait_for slurmctld "${SUDO[@]}" test -f "$DIR/run/slurmctld.pid"
record slurmctld "$DIR/run/slurmctld.pid"
"${SUDO[@]}" env SLURM_CONF="$SLURM_CONF" slurmd
wait_for slurmd "${SUDO[@]}" test -f "$DIR/run/slurmd.pid"
record slurmd "$DIR/run/slurmd.pid"

wait_for "the node ($host idle in sinfo)" bash -c "sinfo -h -N -o '%t' | grep -qx idle"
wait_for "accounting (sacct)" sacct -n -X -S now
say "up in $((SECONDS - t_start)) s (daemons $((SECONDS - t_daemons)) s): $(sinfo -h -N -o '%N %c CPUs %m MB %t')"
say "source $DIR/env.sh   # export SLURM_CONF=$SLURM_CONF"
