#!/bin/bash
# drillid workers as a Slurm job array: each array task is one worker process that
# pulls batches from the coordinator until no job is left (--exit-when-idle).
#
#   export DRILLID_COORDINATOR=https://login1.cluster:8080
#   export DRILLID_WORKER_TOKEN_FILE=$HOME/.drillid/worker-token  # the coordinator's worker token
#   export DRILLID_CA_CERT=$HOME/.drillid/ca.crt  # only for HTTPS with a private CA
#   sbatch deploy/slurm/worker-array.sbatch       # after the job(s) were POSTed
#
# The token travels as a file, never as a variable: DRILLID_WORKER_TOKEN_FILE names a
# file on a filesystem the compute nodes share, holding the worker token (the file the
# coordinator reads with --worker-token-file), `chmod 600`; the worker reads it with
# --token-file (docs/deploy.md, "Tokens and certificates"). So the token is in no
# environment — neither the one sbatch copies into the job (--export=ALL) and Slurm
# keeps in its state, nor /proc/PID/environ of the worker — and on no command line.
# Do not export DRILLID_WORKER_TOKEN: the script refuses to start when it is set (it
# would already be in the job's environment).
#
# 200 workers, at most 50 at once; each gets the CPUs of its allocation. Slurm sends
# SIGTERM 120 s before the time limit (--signal=B:TERM@120, to the batch shell, which
# `exec` made the worker itself), and at once on `scancel`: the worker stops claiming,
# hands back what it has not started, finishes or hands back the rest, and exits 0. A
# batch handed back, or lost with a node (its lease expires), is run again by another
# worker: the result is the same whatever happened (every realization is a pure
# function of the job spec). Any #SBATCH line can be overridden on sbatch's command
# line (e.g. --array=0-7 --cpus-per-task=4); DRILLID_WORKER_BIN names the worker
# binary when it is not `worker` on the PATH.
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
: "${DRILLID_WORKER_TOKEN_FILE:?export DRILLID_WORKER_TOKEN_FILE=FILE (the worker token, chmod 600) before sbatch}"
if [[ -n "${DRILLID_WORKER_TOKEN:-}" ]]; then
  echo "DRILLID_WORKER_TOKEN is set, so the token is in the job's environment:" \
    "unset it (and change the token); pass DRILLID_WORKER_TOKEN_FILE instead" >&2
  exit 2
fi
WORKER="${DRILLID_WORKER_BIN:-worker}"

exec "$WORKER" \
  --coordinator "$DRILLID_COORDINATOR" \
  --token-file "$DRILLID_WORKER_TOKEN_FILE" \
  --threads "${SLURM_CPUS_PER_TASK:-1}" \
  --worker-id "slurm-${SLURM_ARRAY_JOB_ID:-0}-${SLURM_ARRAY_TASK_ID:-0}" \
  --death-timeout 300 \
  --exit-when-idle \
  --log-json
