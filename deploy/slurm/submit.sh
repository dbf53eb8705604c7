#!/usr/bin/env bash
# Sharded evaluation on Slurm: N array tasks of `sccloc eval --shard I/N`, then the merge.
#   deploy/slurm/submit.sh N ROOT REGION OUT [extra `sccloc eval` options...]
# e.g. deploy/slurm/submit.sh 8 /data/thermal-uav taizhou /scratch/eval-taizhou --split test
# SCCLOC=/path/to/sccloc overrides the binary (default: sccloc on PATH).
set -euo pipefail
if [ $# -lt 4 ]; then
  echo "usage: $0 N ROOT REGION OUT [sccloc eval options...]" >&2
  exit 2
fi
N=$1 ROOT=$2 REGION=$3 OUT=$4
shift 4
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$OUT"
export ROOT REGION OUT SHARDS=$N EVAL_ARGS="$*" SCCLOC=${SCCLOC:-sccloc}
array=$(sbatch --parsable --array="1-$N" --export=ALL "$here/eval-shards.sbatch")
merge=$(sbatch --parsable --dependency="afterany:$array" --export=ALL "$here/merge.sbatch")
echo "shards: job $array (array 1-$N); merge: job $merge -> $OUT/merged"
