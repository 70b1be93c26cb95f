#!/bin/bash
# Run experiments/reproduce.py's runs as a Slurm job array, one run per task and core.
# Tested on a one-node Slurm 22.05.8 by experiments/slurm_local_test.sh. Submit from the
# repository root, on a filesystem that the compute nodes share:
#
#   bash experiments/slurm_array.sh --groups screen      # writes the list, submits the array
#   mkdir -p runs; sbatch --array=1-N experiments/slurm_array.sh FILE   # or your own N-line list
#
# Without SLURM_ARRAY_TASK_ID (a plain `bash` call), the arguments go to
# `reproduce.py --print-commands`, the list is written to a file of its own,
# runs/slurm_commands_<time>_<pid>.txt (git-ignored, on the shared filesystem; a later
# submission never rewrites the list of an array still pending), and an array of one task
# per line is submitted. A listing that fails or finds nothing to do leaves no file
# (it says so: pass a fresh --results folder to redo the runs of results/).
# Inside a task, line $SLURM_ARRAY_TASK_ID of the list is run; every line is a
# `reproduce.py --run ENV SETTING SEED` call, which resumes or skips a run as needed.
#SBATCH --job-name=trpo-ou
#SBATCH --array=1-1
#SBATCH --cpus-per-task=1
#SBATCH --mem=2G
#SBATCH --time=02:00:00
#SBATCH --output=runs/slurm-%A_%a.out
set -euo pipefail
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1  # one core per run
if [ -z "${SLURM_ARRAY_TASK_ID:-}" ]; then
    mkdir -p runs
    list="runs/slurm_commands_$(date +%Y%m%d-%H%M%S)_$$.txt"
    trap 'rm -f "$list.tmp"' EXIT
    python experiments/reproduce.py --print-commands "$@" > "$list.tmp"
    n=$(grep -vc '^#' "$list.tmp" || true)  # a '# all N runs ... are done' line runs nothing
    [ "$n" -gt 0 ] || { grep '^#' "$list.tmp" || echo "nothing to do"; exit 0; }
    mv "$list.tmp" "$list"
    code=0
    sbatch --array=1-"$n" "$0" "$list" || code=$?
    # On a failure the list stays: sbatch may have queued the array before it failed.
    echo "$n runs, one task each, listed in $list$([ $code -eq 0 ] || echo "; sbatch failed")"
    exit $code
fi
cd "${SLURM_SUBMIT_DIR:-.}"
line=$(sed -n "${SLURM_ARRAY_TASK_ID}p" "${1:?the list of commands, one per task}")
echo "task $SLURM_ARRAY_TASK_ID: $line"
eval "$line"
