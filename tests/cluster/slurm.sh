#!/usr/bin/env bash
# A one-node SLURM cluster on this machine (controller and node on 127.0.0.1), for
# trying spanbo's cluster path (`[executor] kind = "dask"`, `jobqueue = "slurm"`) on a
# laptop and for the tests marked `cluster`.
#
#   eval "$(tests/cluster/slurm.sh up)"   # install if missing, start; prints the export
#   tests/cluster/slurm.sh status         # sinfo and squeue
#   tests/cluster/slurm.sh down           # cancel every job, stop the daemons
#
# Needs root (apt-get and the daemons). Installs slurm-wlm, slurmctld, slurmd and munge
# from Debian when they are missing. Everything else lives in SPANBO_SLURM_DIR
# (default /tmp/spanbo-slurm): a munge key and socket of its own, slurm.conf, spool
# and state directories, logs. Nothing under /etc is changed, so the client commands
# (sinfo, sbatch, squeue, scancel, and dask-jobqueue, which calls them) need
# SLURM_CONF=$SPANBO_SLURM_DIR/slurm.conf, which `up` prints as an export line on
# stdout. The daemons are started directly (no systemd), at nice 19; the jobs inherit
# it. No cgroups: processes are tracked by /proc (proctrack/linuxproc), tasks are not
# confined (task/none). Both commands are idempotent: `up` on a running cluster only
# waits for it, `down` on a stopped one does nothing.
#
# Settings: SPANBO_SLURM_DIR, SPANBO_SLURM_PORT (slurmctld's port, default 6817;
# slurmd uses the next one), SPANBO_SLURM_TIMEOUT (seconds `up` waits for the node to
# be idle, default 60).
set -euo pipefail

DIR=${SPANBO_SLURM_DIR:-/tmp/spanbo-slurm}
PORT=${SPANBO_SLURM_PORT:-6817}
TIMEOUT=${SPANBO_SLURM_TIMEOUT:-60}
CONF=$DIR/slurm.conf
SOCKET=$DIR/munge/munge.socket
NODE=$(hostname -s)
export SLURM_CONF=$CONF

say() { echo "slurm.sh: $*" >&2; }
die() { say "error: $*"; exit 1; }

install_packages() {
    local missing=()
    command -v slurmctld >/dev/null || missing+=(slurmctld)
    command -v slurmd >/dev/null || missing+=(slurmd)
    command -v sbatch >/dev/null || missing+=(slurm-wlm slurm-client)
    command -v munged >/dev/null || missing+=(munge)
    [ ${#missing[@]} -eq 0 ] && return 0
    [ "$(id -u)" -eq 0 ] || die "missing ${missing[*]}; run as root to install them"
    say "installing ${missing[*]} from Debian"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y --no-install-recommends "${missing[@]}" >&2 \
        || { apt-get update >&2 && apt-get install -y --no-install-recommends "${missing[@]}" >&2; } \
        || die "apt-get install ${missing[*]} failed"
}

alive() {  # alive PIDFILE NAME: the process of the pid file runs and is NAME
    local pid
    [ -s "$1" ] || return 1
    pid=$(cat "$1")
    [ -r "/proc/$pid/comm" ] && [ "$(cat "/proc/$pid/comm")" = "$2" ]
}

node_state() {
    sinfo -h -N -n "$NODE" -o %T 2>/dev/null | head -n1
}

write_conf() {
    local cpus mem
    # nproc alone would answer OMP_NUM_THREADS (set to 1 for the tests)
    cpus=$(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc)
    # slurmd drains a node that has less memory than configured: leave 5% aside
    mem=$(awk '/^MemTotal:/ { printf "%d", $2 / 1024 * 0.95 }' /proc/meminfo)
    cat >"$CONF.new" <<EOF
# written by tests/cluster/slurm.sh: one node, controller and node on 127.0.0.1
ClusterName=spanbo
SlurmctldHost=$NODE(127.0.0.1)
SlurmctldPort=$PORT
SlurmdPort=$((PORT + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$SOCKET
StateSaveLocation=$DIR/ctld
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/run/slurmctld.pid
SlurmdPidFile=$DIR/run/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
SwitchType=switch/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
KillWait=10
MinJobAge=10
NodeName=$NODE NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=local Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
EOF
    mv "$CONF.new" "$CONF"
}

start_munge() {
    alive "$DIR/run/munged.pid" munged && return 0
    if [ ! -s "$DIR/munge/munge.key" ]; then
        mungekey --create --keyfile="$DIR/munge/munge.key" >&2 \
            || dd if=/dev/urandom of="$DIR/munge/munge.key" bs=1 count=1024 status=none
    fi
    chmod 600 "$DIR/munge/munge.key"
    rm -f "$SOCKET" "$SOCKET.lock"
    nice -n 19 munged --force --socket="$SOCKET" --key-file="$DIR/munge/munge.key" \
        --pid-file="$DIR/run/munged.pid" --log-file="$DIR/log/munged.log" \
        --seed-file="$DIR/munge/munged.seed" >&2 || die "munged did not start ($DIR/log/munged.log)"
}

up() {
    install_packages
    if [ -f "$CONF" ] && alive "$DIR/run/slurmctld.pid" slurmctld; then
        case "$(node_state)" in
            idle|mixed|allocated)
                say "already up: node $NODE $(node_state)"
                echo "export SLURM_CONF=$CONF"
                return 0 ;;
        esac
    fi
    mkdir -p "$DIR"/{munge,run,log,ctld,spool}
    chmod 700 "$DIR/munge"
    write_conf
    start_munge
    if ! alive "$DIR/run/slurmctld.pid" slurmctld; then
        # -c: no jobs recovered from an earlier cluster of this directory
        nice -n 19 slurmctld -c -f "$CONF" >&2 || die "slurmctld did not start ($DIR/log/slurmctld.log)"
    fi
    if ! alive "$DIR/run/slurmd.pid" slurmd; then
        nice -n 19 slurmd -f "$CONF" -N "$NODE" >&2 || die "slurmd did not start ($DIR/log/slurmd.log)"
    fi
    local t0=$SECONDS state=""
    while [ $((SECONDS - t0)) -lt "$TIMEOUT" ]; do
        state=$(node_state)
        case "$state" in
            idle) say "up: node $NODE idle ($(sinfo -h -N -n "$NODE" -o %c) CPUs), SLURM_CONF=$CONF"
                  echo "export SLURM_CONF=$CONF"
                  return 0 ;;
            down*|drain*) scontrol update nodename="$NODE" state=resume >/dev/null 2>&1 || true ;;
        esac
        sleep 1
    done
    die "node $NODE not idle after ${TIMEOUT}s (state: ${state:-no answer}); logs in $DIR/log"
}

stop() {  # stop PIDFILE NAME
    alive "$1" "$2" || { rm -f "$1"; return 0; }
    local pid i
    pid=$(cat "$1")
    kill "$pid" 2>/dev/null || true
    for i in $(seq 1 100); do
        [ -d "/proc/$pid" ] || break
        sleep 0.1
    done
    [ -d "/proc/$pid" ] && kill -9 "$pid" 2>/dev/null || true
    rm -f "$1"
}

down() {
    if [ -f "$CONF" ] && alive "$DIR/run/slurmctld.pid" slurmctld; then
        local jobs i
        jobs=$(squeue -h -o %i 2>/dev/null || true)
        if [ -n "$jobs" ]; then
            say "cancelling jobs: $(echo $jobs)"
            # shellcheck disable=SC2086
            scancel $jobs 2>/dev/null || true
            for i in $(seq 1 30); do
                [ -z "$(squeue -h -o %i 2>/dev/null)" ] && break
                sleep 1
            done
        fi
    fi
    stop "$DIR/run/slurmd.pid" slurmd
    stop "$DIR/run/slurmctld.pid" slurmctld
    stop "$DIR/run/munged.pid" munged
    # job steps whose daemon is gone (slurmstepd outlives slurmd by design)
    local pid
    for pid in $(pgrep -x slurmstepd 2>/dev/null || true); do
        if tr '\0' ' ' <"/proc/$pid/environ" 2>/dev/null | grep -q "SLURM_CONF=$CONF"; then
            kill -9 "$pid" 2>/dev/null || true
        fi
    done
    rm -rf "$DIR"
    say "down"
}

status() {
    sinfo -N -l || true
    squeue || true
}

case "${1:-}" in
    up) up ;;
    down) down ;;
    status) status ;;
    *) echo "usage: $0 up|down|status" >&2; exit 2 ;;
esac
