#!/bin/bash
# Test experiments/slurm_array.sh on a real one-node Slurm cluster started on this machine.
#
#   sudo bash experiments/slurm_local_test.sh      # from anywhere; about a minute
#
# Installs Debian's slurm-wlm and munge if missing (apt-get), starts munged (unless one
# runs already), slurmctld and slurmd with a minimal slurm.conf in a temporary folder,
# submits an array of 2 tiny Pendulum-v1 runs through experiments/slurm_array.sh, checks
# that both array tasks completed, that both runs reached their budget and that
# `reproduce.py --print-commands` prints nothing after. It stops every daemon it started
# and removes its folder, also when a step fails. Needs root: it starts slurmd and
# installs packages. Not part of the test suite (see docs/distributed.md).
set -euo pipefail
cd "$(dirname "$0")/.."
[ "$(id -u)" -eq 0 ] || { echo "slurm_local_test.sh: run as root (it starts slurmd)" >&2; exit 1; }
if ! command -v slurmctld > /dev/null || ! command -v munged > /dev/null; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge > /dev/null
fi

work=$(mktemp -d)
pids=()
stop() {  # the daemons this script started, by PID, then its folder
    for pid in "${pids[@]}"; do kill "$pid" 2> /dev/null || true; done
    for pid in "${pids[@]}"; do while kill -0 "$pid" 2> /dev/null; do sleep 0.2; done; done
    rm -rf "$work"
}
trap stop EXIT

# munge authenticates slurmctld and slurmd to each other; it runs as its own user.
if [ ! -S /run/munge/munge.socket.2 ]; then
    [ -f /etc/munge/munge.key ] || runuser -u munge -- mungekey --create
    mkdir -p /run/munge && chown munge:munge /run/munge
    runuser -u munge -- munged --pid-file=/run/munge/munged.pid  # it forks, then writes it
    for _ in $(seq 50); do [ -S /run/munge/munge.socket.2 ] && break; sleep 0.1; done
    pids+=("$(cat /run/munge/munged.pid)")
fi

node=$(hostname -s)
memory=$(awk '/MemTotal/ { print int($2 / 1024 * 0.9) }' /proc/meminfo)  # MB, as slurmd sees
export SLURM_CONF="$work/slurm.conf"  # read by slurmctld, slurmd, sbatch and scontrol alike
mkdir -p "$work/state" "$work/spool"
cat > "$SLURM_CONF" <<EOF
ClusterName=trpo-ou-test
SlurmctldHost=$node
SlurmUser=root
SlurmctldPort=16817
SlurmdPort=16818
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
NodeName=$node CPUs=$(nproc) RealMemory=$memory State=UNKNOWN
PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
slurmctld -i
slurmd
for _ in $(seq 100); do  # both write their PID files once they run
    [ -s "$work/slurmctld.pid" ] && [ -s "$work/slurmd.pid" ] && break
    sleep 0.1
done
pids+=("$(cat "$work/slurmctld.pid")" "$(cat "$work/slurmd.pid")")
for _ in $(seq 100); do
    sinfo -h -o %T 2> /dev/null | grep -qx idle && break
    sleep 0.2
done
echo "Slurm $(sinfo -V | cut -d' ' -f2), node $node: $(sinfo -h -o '%c CPUs, %m MB, %T')"

# The grid: 2 tiny runs, each a task of the array that slurm_array.sh submits.
grid=(--groups paper --envs Pendulum-v1 --settings trpo --seeds 0 1 --total-steps 2000
      --results "$work/results" --trpo-flags "--batch-steps 200 --hidden 16,16 --eval-every 0")
submitted=$(bash experiments/slurm_array.sh "${grid[@]}")
echo "$submitted"
job=$(echo "$submitted" | awk '/Submitted batch job/ { print $4 }')
[ -n "$job" ] || { echo "FAIL: no job was submitted" >&2; exit 1; }
for _ in $(seq 600); do  # until no task of the array is pending or running
    [ -z "$(squeue -h -j "$job" 2> /dev/null)" ] && break
    sleep 0.5
done

states=$(scontrol -o show job "$job" | grep -o 'JobState=[A-Z]*' | sort | uniq -c)
echo "array job $job: $states"
[ "$(scontrol -o show job "$job" | grep -c 'JobState=COMPLETED')" -eq 2 ] ||
    { echo "FAIL: not both tasks completed; see runs/slurm-${job}_*.out" >&2; exit 1; }
for seed in 0 1; do
    last=$(tail -1 "$work/results/Pendulum-v1/trpo/seed$seed/progress.csv" | cut -d, -f2)
    [ "$last" -ge 2000 ] || { echo "FAIL: seed $seed stopped at $last steps" >&2; exit 1; }
done
left=$(python experiments/reproduce.py --print-commands "${grid[@]}" | grep -v '^#' || true)
[ -z "$left" ] || { echo "FAIL: runs left to do: $left" >&2; exit 1; }
rm -f runs/slurm-"$job"_*.out "$(echo "$submitted" | awk '/listed in/ { print $NF }')"
echo "OK: both runs finished through the Slurm array, nothing left to do"
