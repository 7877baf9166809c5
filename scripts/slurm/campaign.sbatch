#!/usr/bin/env bash
# One shard of a hoverguard Monte-Carlo campaign per task of a Slurm job array.
#
#   sbatch --array=1-100 scripts/slurm/campaign.sbatch OUT --scenario paper-sim --seeds 0..100000
#
# OUT is the campaign's folder, on a file system every node sees; the other
# arguments are `runtime sim`'s. Task k of the array flies shard
# (k − min) / step of SLURM_ARRAY_TASK_COUNT (`--shard auto`) and writes
# OUT/shard-I-of-N.json. A shard already there is not flown again, so a
# campaign resubmitted after an interruption flies only what is missing.
# Merge with scripts/slurm/merge.sbatch (scripts/slurm/submit.sh does both).
# The binary: $HOVERGUARD_RUNTIME, else target/release/runtime of the
# folder sbatch was called from.
#SBATCH --job-name=hg-campaign
#SBATCH --cpus-per-task=1
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
out=${1:?usage: sbatch --array=… campaign.sbatch OUT SIM-ARGS…}
shift
runtime=${HOVERGUARD_RUNTIME:-${SLURM_SUBMIT_DIR:-.}/target/release/runtime}
mkdir -p "$out"
exec "$runtime" sim "$@" --shard auto --out "$out"
