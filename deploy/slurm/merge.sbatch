#!/usr/bin/env bash
# Merges the shards of deploy/slurm/eval-shards.sbatch into OUT/merged (no GPU needed). Queued
# by submit.sh after the whole array (afterany: it runs even if a shard failed, and then says
# which shard is incomplete or missing and exits non-zero).
#SBATCH --job-name=sccloc-merge
#SBATCH --cpus-per-task=1
#SBATCH --time=00:30:00
#SBATCH --output=%x-%j.log
set -euo pipefail
: "${SCCLOC:=sccloc}" "${OUT:?}" "${SHARDS:?}"
dirs=()
for i in $(seq 1 "$SHARDS"); do dirs+=("$OUT/shard-$i-of-$SHARDS"); done
exec "$SCCLOC" merge "${dirs[@]}" --out "$OUT/merged" --force
