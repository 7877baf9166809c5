#!/usr/bin/env bash
# Submits a campaign or a sweep as a Slurm job array, and its merge as a
# job that runs when every task has succeeded. Prints the two job ids.
#
#   scripts/slurm/submit.sh campaign OUT --array=1-100 -- --scenario paper-sim --seeds 0..100000
#   scripts/slurm/submit.sh sweep OUT --array=0-19 -- --grid detector.j_th=0.05:0.5:10 --seeds 0..200
#
# Options before `--` go to sbatch (the array, a partition, a time limit);
# after it, to `runtime sim` or `runtime sweep`.
set -euo pipefail
kind=${1:?usage: submit.sh campaign|sweep OUT SBATCH-OPTIONS… -- ARGS…}
out=${2:?usage: submit.sh campaign|sweep OUT SBATCH-OPTIONS… -- ARGS…}
shift 2
case "$kind" in campaign | sweep) ;; *) echo "submit.sh: campaign or sweep, not $kind" >&2; exit 2 ;; esac
opts=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do opts+=("$1"); shift; done
[ "${1:-}" = "--" ] && shift
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out"
array=$(sbatch --parsable "${opts[@]}" --output="$out/%x-%A_%a.out" "$here/$kind.sbatch" "$out" "$@")
merge=$(sbatch --parsable --dependency=afterok:"${array%%;*}" --output="$out/%x-%j.out" "$here/merge.sbatch" "$out")
echo "${array%%;*} $merge"
