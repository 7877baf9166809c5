#!/usr/bin/env bash
# Merges the shards in OUT into OUT/merged/ (summary.json or sweep.json,
# tables and figures) and OUT/merged.json: run it after the array, with
# --dependency=afterok:ARRAY_JOB_ID. `runtime merge` refuses (exit 2) a
# missing, overlapping or mismatched shard, naming the seeds or the files.
#SBATCH --job-name=hg-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=%x-%j.out
set -euo pipefail
out=${1:?usage: sbatch --dependency=afterok:ID merge.sbatch OUT}
runtime=${HOVERGUARD_RUNTIME:-${SLURM_SUBMIT_DIR:-.}/target/release/runtime}
shopt -s nullglob
shards=("$out"/shard-*-of-*.json "$out"/sweep-shard-*-of-*.json)
[ ${#shards[@]} -gt 0 ] || { echo "merge.sbatch: no shard files in $out" >&2; exit 2; }
"$runtime" merge "${shards[@]}" --out "$out/merged" --json >"$out/merged.json.tmp"
mv "$out/merged.json.tmp" "$out/merged.json"
