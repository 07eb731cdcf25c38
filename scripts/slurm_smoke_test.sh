#!/usr/bin/env bash
# A real single-node Slurm cluster on localhost, and the `smoke` study run on it with
# `isorl study run smoke --slurm`: the job array runs every cell, and the report reads them.
# Needs root (it installs Debian's slurmctld, slurmd, slurm-client and munge, and starts the
# daemons); .ci/run calls it. Usage: scripts/slurm_smoke_test.sh [PATH_TO_ISORL]
set -euo pipefail
cd "$(dirname "$0")/.."
ISORL="${1:-$PWD/target/release/isorl}"
[[ $(id -u) -eq 0 ]] || { echo "slurm_smoke_test.sh needs root"; exit 1; }

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  apt-get install -y -qq --no-install-recommends slurmctld slurmd slurm-client munge \
    || { apt-get update -qq && apt-get install -y -qq --no-install-recommends slurmctld slurmd slurm-client munge; }
fi

# munge: a key and the daemon (as the munge user, as Debian runs it).
mkdir -p /etc/munge /var/lib/munge /var/log/munge /run/munge
[[ -s /etc/munge/munge.key ]] || mungekey --create --force
chown -R munge:munge /etc/munge /var/lib/munge /var/log/munge /run/munge
chmod 0700 /etc/munge; chmod 0400 /etc/munge/munge.key
pgrep -x munged >/dev/null || runuser -u munge -- /usr/sbin/munged

# slurm.conf: one node (this machine), one partition, no accounting, no cgroups.
CPUS=$(nproc)
CONF_DIR=/etc/slurm
mkdir -p "$CONF_DIR" /var/spool/slurmctld /var/spool/slurmd /var/log/slurm
cat > "$CONF_DIR/slurm.conf" <<CONF
ClusterName=isorl-ci
SlurmctldHost=localhost
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
NodeName=localhost CPUs=$CPUS State=UNKNOWN
PartitionName=ci Nodes=localhost Default=YES MaxTime=INFINITE State=UP
CONF
pgrep -x slurmctld >/dev/null || slurmctld
pgrep -x slurmd >/dev/null || slurmd
for _ in $(seq 1 60); do
  sinfo -h -o %T 2>/dev/null | grep -qE '^(idle|mixed|allocated)' && break
  sleep 1
done
sinfo

OUT=$(mktemp -d)/study-smoke
"$ISORL" study run smoke --out "$OUT" --slurm --slurm-arg=--cpus-per-task=1 --array-throttle 2
JOB=$(tail -n 1 "$OUT/slurm/jobs.txt")
echo "job array $JOB submitted"
for _ in $(seq 1 600); do
  [[ -z "$(squeue -h -j "$JOB" 2>/dev/null)" ]] && break
  sleep 1
done
"$ISORL" study status "$OUT"
# The JSON is read whole before it is searched: in `isorl … | grep -q`, grep may exit on its
# match before isorl's last write, which then ends isorl with SIGPIPE (as any Unix tool), and
# pipefail fails the check. On a failure the status is printed.
STATUS=$("$ISORL" study status "$OUT" --json)
grep -q '"finished": 4' <<<"$STATUS" \
  || { echo "not every cell finished:"; echo "$STATUS"; cat "$OUT"/logs/slurm-*.log; exit 1; }
"$ISORL" study report "$OUT" --json > "$OUT/report.json"
grep -q '"runs": 4' "$OUT/report.json" || { cat "$OUT/report.json"; exit 1; }
echo "slurm smoke study: 4 cells run by the job array, report written"
