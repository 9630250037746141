#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, for the Slurm integration tests (tests/slurm.rs).
#
#   scripts/setup_slurm.sh          install (Debian's slurm-wlm + munge, as root), configure,
#                                   start munged, slurmctld and slurmd, and wait until the node
#                                   is idle; idempotent (a no-op while the cluster is up)
#   scripts/setup_slurm.sh stop     stop the daemons this script started (by their pid files)
#
# Everything lives in $CASCADE_SLURM_DIR (default /tmp/cascade-slurm): slurm.conf, state,
# spool, logs, pid files. Clients find the cluster through SLURM_CONF=<dir>/slurm.conf, which
# this script prints as its last line (`export SLURM_CONF=…`) and tests/slurm.rs sets itself.
# The settings (root as SlurmUser, no cgroups, no systemd) are for a test cluster inside one
# machine, not for production.
set -euo pipefail
DIR="${CASCADE_SLURM_DIR:-/tmp/cascade-slurm}"
CONF="$DIR/slurm.conf"
export SLURM_CONF="$CONF"

stop() {
    for d in slurmd slurmctld munged; do
        local pidfile="$DIR/$d.pid"
        if [ -f "$pidfile" ]; then
            kill "$(cat "$pidfile")" 2>/dev/null || true
            rm -f "$pidfile"
        fi
    done
}

if [ "${1:-}" = "stop" ]; then
    stop
    exit 0
fi

up() {
    [ -f "$CONF" ] && command -v sinfo >/dev/null &&
        sinfo -h -o '%t' 2>/dev/null | grep -qE '^(idle|mix|alloc)'
}
if up; then
    echo "setup_slurm: the cluster is up"
    echo "export SLURM_CONF=$CONF"
    exit 0
fi

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    if [ "$(id -u)" -ne 0 ]; then
        echo "setup_slurm: needs root to install slurm-wlm and munge (apt-get)" >&2
        exit 1
    fi
    echo "setup_slurm: apt-get install slurm-wlm munge"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi

stop
mkdir -p "$DIR"/{state,spool,log}
host="$(hostname -s)"
cpus="$(nproc)"
mem_mb="$(awk '/MemTotal/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)"
cat >"$CONF" <<EOF
# Written by cascade-rl's scripts/setup_slurm.sh: a one-node test cluster.
ClusterName=cascade-test
SlurmctldHost=$host
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SchedulerType=sched/backfill
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
JobCompType=jobcomp/none
MpiDefault=none
MinJobAge=600
NodeName=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
EOF

# munge: a key of 1024 random bytes owned by munge, mode 400, and the daemon as munge.
install -d -o munge -g munge -m 700 /etc/munge /var/lib/munge /var/log/munge
install -d -o munge -g munge -m 755 /run/munge
if [ ! -s /etc/munge/munge.key ]; then
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown munge:munge /etc/munge/munge.key
chmod 400 /etc/munge/munge.key
if ! pgrep -x munged >/dev/null; then
    su -s /bin/sh munge -c "munged --force --pid-file=/run/munge/munged.pid"
    cp /run/munge/munged.pid "$DIR/munged.pid"
fi

slurmctld -f "$CONF"
slurmd -f "$CONF"
for _ in $(seq 1 60); do
    if up; then
        echo "setup_slurm: node $host idle ($cpus CPUs)"
        echo "export SLURM_CONF=$CONF"
        exit 0
    fi
    # A node that came back from a previous run may still be marked down.
    scontrol update nodename="$host" state=resume 2>/dev/null || true
    sleep 1
done
echo "setup_slurm: the node did not become idle; see $DIR/log/" >&2
sinfo >&2 || true
exit 1
