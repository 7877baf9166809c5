#!/usr/bin/env bash
# One shard of a hoverguard parameter sweep's grid points per task of a
# Slurm job array.
#
#   sbatch --array=0-19 scripts/slurm/sweep.sbatch OUT --scenario bebop-hover \
#       --grid outer.ka_pos=0:1:11 --grid outer.ka_neg=0:0.5:11 --seeds 0..200 --controller pd,ftc1
#
# OUT is the sweep's folder; the other arguments are `runtime sweep`'s. Each
# task flies shard (k − min) / step of the grid's points, every point on
# the same seeds, and writes OUT/sweep-shard-I-of-N.json (not flown again if
# it is there). Merge with scripts/slurm/merge.sbatch.
#SBATCH --job-name=hg-sweep
#SBATCH --cpus-per-task=1
#SBATCH --output=%x-%A_%a.out
set -euo pipefail
out=${1:?usage: sbatch --array=… sweep.sbatch OUT SWEEP-ARGS…}
shift
runtime=${HOVERGUARD_RUNTIME:-${SLURM_SUBMIT_DIR:-.}/target/release/runtime}
mkdir -p "$out"
exec "$runtime" sweep "$@" --shard auto --out "$out"
