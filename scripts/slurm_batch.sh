#!/usr/bin/env bash
# A SLURM job array for a leuko batch: each array task runs one shard into the shared output
# folder; the last shard to finish merges (results.csv, summary.json, charts). Realizations
# already written are skipped, so a requeued or resubmitted array only does what is missing.
#
#   sbatch --array=0-15 scripts/slurm_batch.sh cases/recruitment_batch.toml out/recruitment
#
#SBATCH --job-name=leuko-batch
#SBATCH --cpus-per-task=4
#SBATCH --time=02:00:00
#SBATCH --requeue
set -euo pipefail
batch=${1:?batch file}
out=${2:?output folder (shared by all tasks)}
exec leuko batch "$batch" --out "$out" \
    --shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}" \
    --threads "${SLURM_CPUS_PER_TASK:-1}"
