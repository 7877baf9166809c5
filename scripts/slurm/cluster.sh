#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for hoverguard's Slurm test:
# Debian's slurmctld, slurmd and munge, configured for localhost, every file
# (config, key, state, logs, sockets) in one folder.
#
#   scripts/slurm/cluster.sh start DIR   install what is missing, start, wait for the node
#   scripts/slurm/cluster.sh stop DIR    stop every daemon started from DIR, and check
#   scripts/slurm/cluster.sh env DIR     print the SLURM_CONF to export for sbatch, sacct…
#
# Needs root (the daemons run as root). Job completions are kept in
# DIR/jobcomp.txt (jobcomp/filetxt), which `sacct --completion` reads: no
# database is needed.
set -euo pipefail
cmd=${1:?usage: cluster.sh start|stop|env DIR}
dir=${2:?usage: cluster.sh start|stop|env DIR}
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)
conf="$dir/slurm.conf"
sock="$dir/munge/munge.socket"

stop() {
  for d in slurmd slurmctld; do
    if [ -f "$dir/$d.pid" ]; then
      kill "$(cat "$dir/$d.pid")" 2>/dev/null || true
    fi
  done
  for d in slurmd slurmctld; do
    for _ in $(seq 50); do
      [ -f "$dir/$d.pid" ] && kill -0 "$(cat "$dir/$d.pid")" 2>/dev/null || break
      sleep 0.2
    done
    [ -f "$dir/$d.pid" ] && kill -9 "$(cat "$dir/$d.pid")" 2>/dev/null || true
    rm -f "$dir/$d.pid"
  done
  if [ -S "$sock" ]; then
    munged --stop --socket="$sock" >/dev/null 2>&1 || true
  fi
  # whatever was started from this folder and is still there
  pkill -f -- "$dir/" 2>/dev/null || true
  sleep 0.2
  if pgrep -f -- "$dir/" >/dev/null; then
    echo "cluster.sh: still running after stop: $(pgrep -af -- "$dir/")" >&2
    exit 1
  fi
}

case "$cmd" in
env)
  echo "export SLURM_CONF=$conf"
  exit 0
  ;;
stop)
  stop
  exit 0
  ;;
start) ;;
*)
  echo "cluster.sh: unknown command $cmd (start, stop or env)" >&2
  exit 2
  ;;
esac

if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
  echo "cluster.sh: installing slurmctld, slurmd, slurm-client and munge (Debian's)" >&2
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurmctld slurmd slurm-client munge; } >"$dir/apt.log" 2>&1 ||
    { echo "cluster.sh: apt-get install failed; see $dir/apt.log" >&2; exit 1; }
fi

host=$(hostname -s)
cpus=$(nproc)
mem=$(awk '/MemTotal/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)
mkdir -p "$dir/munge" "$dir/state" "$dir/spool" "$dir/jobs"
chmod 700 "$dir" "$dir/munge"
[ -f "$dir/munge/munge.key" ] || { dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none; chmod 400 "$dir/munge/munge.key"; }
cat >"$conf" <<CONF
ClusterName=hoverguard
SlurmctldHost=$host
AuthType=auth/munge
AuthInfo=socket=$sock
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
SlurmctldPort=16817
SlurmdPort=16818
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/filetxt
JobCompLoc=$dir/jobcomp.txt
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
# a batch job starts as soon as a CPU is free: by default Slurm may hold it
# up to 3 s (batch_sched_delay), which only slows a one-node cluster down
SchedulerParameters=batch_sched_delay=0
MaxArraySize=10001
DefMemPerCPU=1024
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=main Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF

munged --socket="$sock" --key-file="$dir/munge/munge.key" --pid-file="$dir/munge/munged.pid" \
  --log-file="$dir/munge/munged.log" --seed-file="$dir/munge/munged.seed" --force
export SLURM_CONF="$conf"
slurmctld -f "$conf"
slurmd -f "$conf"
for _ in $(seq 100); do
  state=$(sinfo -h -N -o '%T' 2>/dev/null | head -1 || true)
  case "$state" in
  idle*) echo "cluster.sh: node $host is up ($cpus CPUs); export SLURM_CONF=$conf" >&2; exit 0 ;;
  esac
  sleep 0.3
done
echo "cluster.sh: the node did not come up (state '${state:-none}'); logs in $dir" >&2
tail -5 "$dir/slurmctld.log" "$dir/slurmd.log" >&2 || true
stop
exit 1
