#!/usr/bin/env bash
# One shard of a sharded `sccloc eval` per array task; submit with deploy/slurm/submit.sh, which
# also queues the merge. Each task writes OUT/shard-I-of-N. Always `--resume`: a requeued or
# preempted task (Slurm sends SIGTERM, sccloc writes what it has and exits 143) continues where
# it stopped. Exit 1 (some queries failed, the shard complete) is a normal result: reported as 0
# so the array is not marked failed.
#SBATCH --job-name=sccloc-eval
#SBATCH --gres=gpu:1
#SBATCH --cpus-per-task=4
#SBATCH --time=08:00:00
#SBATCH --requeue
#SBATCH --output=%x-%A_%a.log
set -uo pipefail
: "${SCCLOC:=sccloc}" "${ROOT:?}" "${REGION:?}" "${OUT:?}"
N=${SHARDS:-$SLURM_ARRAY_TASK_COUNT}
I=$SLURM_ARRAY_TASK_ID
# shellcheck disable=SC2086 # EVAL_ARGS is a list of options on purpose
"$SCCLOC" eval --root "$ROOT" --region "$REGION" --shard "$I/$N" --resume --out "$OUT/shard-$I-of-$N" ${EVAL_ARGS:-}
rc=$?
if [ "$rc" -le 1 ]; then exit 0; fi
exit "$rc"
