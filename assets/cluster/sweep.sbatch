#!/bin/bash
# An mpclab parameter sweep as a Slurm job array, and the merge job that runs
# when every task of the array has ended successfully.
#
#   sbatch assets/cluster/sweep.sbatch                  # 3 tasks (the --array below)
#   sbatch --array=1-16 assets/cluster/sweep.sbatch     # 16 shards
#
# Each task runs `mpclab sweep` on its share of the cells: it reads its shard
# from SLURM_ARRAY_TASK_ID, _MIN and _MAX, so the number of shards is the size
# of the array, whatever --array says. The first task submits the merge job
# once, with --dependency=afterok on the whole array; its id is written to
# $SWEEP_DIR/merge-<array job id>.jobid. When a task failed or was cancelled,
# submit the same array again (the same --array: the shards are the array's
# tasks, so a single index would be a shard of one, i.e. every cell): every
# task skips its complete cells, so only the missing ones run, and the new
# array submits a new merge job.
#
# Settings come from the environment, which sbatch passes on to the job:
#   MPCLAB      the mpclab binary                       [mpclab on PATH]
#   SWEEP_DIR   the sweep directory, on a file system every node shares
#                                                      [$SLURM_SUBMIT_DIR/sweep]
#   SWEEP_OUT   where the merge writes sweep.csv and figures/ [$SWEEP_DIR/merged]
#   SWEEP_ARGS  the grid and Monte-Carlo flags of `mpclab sweep` [below]
#SBATCH --job-name=mpclab-sweep
#SBATCH --array=1-3
#SBATCH --cpus-per-task=2
#SBATCH --output=mpclab-sweep-%A_%a.log
set -euo pipefail

MPCLAB=${MPCLAB:-mpclab}
SWEEP_DIR=${SWEEP_DIR:-${SLURM_SUBMIT_DIR:-$PWD}/sweep}
SWEEP_OUT=${SWEEP_OUT:-$SWEEP_DIR/merged}
SWEEP_ARGS=${SWEEP_ARGS:---plant sine,shifted-sine --sigma 0.1:0.5:0.1 --a 1,2,4 --horizon 3,5 --controllers init,spline,dp11,static,opt --runs 500}

if [ -z "${SLURM_ARRAY_TASK_ID:-}" ]; then
    echo "sweep.sbatch: not a task of a Slurm job array; submit it with sbatch" >&2
    exit 2
fi
mkdir -p "$SWEEP_DIR"

# The first task submits the merge, once per array job: the noclobber write
# of the job-id file fails for a requeued task.
if [ "$SLURM_ARRAY_TASK_ID" = "${SLURM_ARRAY_TASK_MIN:-}" ] &&
    (set -o noclobber; : >"$SWEEP_DIR/merge-$SLURM_ARRAY_JOB_ID.jobid") 2>/dev/null; then
    merge_cmd=$(printf '%q ' "$MPCLAB" merge "$SWEEP_DIR" --out "$SWEEP_OUT")
    merge_id=$(sbatch --parsable --job-name=mpclab-merge \
        --dependency="afterok:$SLURM_ARRAY_JOB_ID" --kill-on-invalid-dep=yes \
        --cpus-per-task=1 --output="mpclab-merge-%j.log" --wrap "$merge_cmd")
    echo "$merge_id" >"$SWEEP_DIR/merge-$SLURM_ARRAY_JOB_ID.jobid"
    echo "sweep.sbatch: merge job $merge_id runs after array job $SLURM_ARRAY_JOB_ID"
fi

threads=()
if [ -n "${SLURM_CPUS_PER_TASK:-}" ]; then
    threads=(--threads "$SLURM_CPUS_PER_TASK")
fi
# SWEEP_ARGS is split into words on purpose (flags and their values).
# shellcheck disable=SC2086
exec "$MPCLAB" sweep $SWEEP_ARGS "${threads[@]}" --out "$SWEEP_DIR"
