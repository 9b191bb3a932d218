#!/bin/bash
# drillid workers as a Slurm job array: each array task is one worker process that
# pulls batches from the coordinator until no job is left (--exit-when-idle).
#
#   export DRILLID_COORDINATOR=http://login1.cluster:8080
#   export DRILLID_WORKER_TOKEN=…            # the coordinator's worker token
#   sbatch deploy/slurm/worker-array.sbatch  # after the job(s) were POSTed
#
# 200 workers, at most 50 at once; each gets the CPUs of its allocation. Slurm sends
# SIGTERM 120 s before the time limit (--signal=B:TERM@120, to the batch shell, which
# `exec` made the worker itself): the worker stops claiming, hands back what it has
# not started, finishes or hands back the rest, and exits 0. A batch handed back, or
# lost with a node (its lease expires), is run again by another worker: the result is
# the same whatever happened (every realization is a pure function of the job spec).
#
#SBATCH --job-name=drillid-worker
#SBATCH --array=0-199%50
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --mem-per-cpu=1G
#SBATCH --time=04:00:00
#SBATCH --signal=B:TERM@120
#SBATCH --output=drillid-worker-%A_%a.log
#SBATCH --export=ALL

set -euo pipefail
: "${DRILLID_COORDINATOR:?export DRILLID_COORDINATOR=http://HOST:PORT before sbatch}"
WORKER="${DRILLID_WORKER_BIN:-worker}"

exec "$WORKER" \
  --coordinator "$DRILLID_COORDINATOR" \
  --threads "${SLURM_CPUS_PER_TASK:-1}" \
  --worker-id "slurm-${SLURM_ARRAY_JOB_ID:-0}-${SLURM_ARRAY_TASK_ID:-0}" \
  --death-timeout 300 \
  --exit-when-idle \
  --log-json
