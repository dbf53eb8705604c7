#!/usr/bin/env bash
# The end-to-end accuracy measurement of docs/results.md (history: docs/benchmarks.md,
# "End-to-end localization"): for each mmim pair given, `sccloc simulate` builds a scene with
# exact telemetry and one with noisy telemetry (heading ±10°, pitch ±3°, height ±5 %),
# `sccloc eval` runs it with the paper's defaults, and one markdown table of the summaries is
# printed.
#
#   scripts/eval-scenes.sh OUT PAIR_DIR...
#   scripts/eval-scenes.sh /tmp/e2e data/mmim/Optical_Optical/OO2 data/mmim/Map_Optical/MO3
#
# Scene parameters: 6 queries of 320×256 px, 100–160 m above the view centre, pitch −90…−75°,
# synthetic DSM, seed 11 (SCENE_SEED, QUERIES override). Extra arguments for eval: EVAL_ARGS;
# another binary: SCCLOC_BIN. RANSAC_SEED=K runs eval with `--seed K` (every random choice of
# the run: the matcher's and C-SATSF's RANSACs, PnP) instead of 0: the
# accuracy moves by several points between seeds (docs/results.md), so compare
# configurations over more than one.
set -euo pipefail
[ $# -ge 2 ] || { sed -n 2,16p "$0"; exit 2; }
out=$1
shift
here="$(cd "$(dirname "$0")/.." && pwd)"
# The checkout's own binary is built (a no-op when up to date) so a stale one is never measured.
target_dir="${CARGO_TARGET_DIR:-target}"
case "$target_dir" in /*) ;; *) target_dir="$here/$target_dir" ;; esac
bin="${SCCLOC_BIN:-$target_dir/release/sccloc}"
[ -n "${SCCLOC_BIN:-}" ] || (cd "$here" && cargo build --release --locked --bin sccloc)
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
seed=${SCENE_SEED:-11}
seed_args=()
if [ -n "${RANSAC_SEED:-}" ]; then
    seed_args=(--seed "$RANSAC_SEED")
fi
queries=${QUERIES:-6}
mkdir -p "$out"
for pair in "$@"; do
    name=$(basename "$pair")
    for tel in exact noisy; do
        scene="$out/scene_${tel}_$name"
        errs=()
        [ "$tel" = noisy ] && errs=(--yaw-error 10 --pitch-error 3 --height-error-percent 5)
        rm -rf "$scene"
        if ! "$bin" simulate --pair "$pair" --out "$scene" --region sim --queries "$queries" \
            --pitch=-90,-75 --seed "$seed" "${errs[@]}" >/dev/null; then
            echo "eval-scenes: no scene from $pair (see the error above); skipped" >&2
            continue
        fi
        # The scene was just rebuilt: --force replaces the last results. Exit 1 (some queries
        # failed, the run complete) is a result for the table, not an error.
        rc=0
        # shellcheck disable=SC2086
        "$bin" eval --root "$scene" --region sim --out "$out/eval_${tel}_$name" --force --quiet "${seed_args[@]}" ${EVAL_ARGS:-} >/dev/null || rc=$?
        [ "$rc" -le 1 ] || exit "$rc"
    done
done
python3 - "$out" "$@" <<'EOF'
import json, sys, os
out, pairs = sys.argv[1], [os.path.basename(p) for p in sys.argv[2:]]
print("| telemetry | scene | queries | failures | Recall@5 % | Acc@5 % | Acc@10 % | Acc@20 % | median m | s/query |")
print("|---|---|---|---|---|---|---|---|---|---|")
tot = {}
for tel in ("exact", "noisy"):
    for p in pairs:
        if not os.path.exists(f"{out}/eval_{tel}_{p}/summary.json"):
            continue
        s = json.load(open(f"{out}/eval_{tel}_{p}/summary.json"))
        n = s["n_queries"]
        print(f"| {tel} | {p} | {n} | {s['failures']} | {s['recall_at']['5']:.0f} | {s['acc_at_5']:.0f} | "
              f"{s['acc_at_10']:.0f} | {s['acc_at_20']:.0f} | {s['median_error_m']:.2f} | {s['time_per_query_s']:.1f} |")
        # Queries within each threshold (percentages back to counts), summed over scenes.
        hits = [v * n / 100 for v in (s["recall_at"]["5"], s["acc_at_5"], s["acc_at_10"], s["acc_at_20"])]
        t = tot.setdefault(tel, [0, [0.0] * 4])
        t[0] += n
        t[1] = [a + b for a, b in zip(t[1], hits)]
for tel, (n, (r5, a5, a10, a20)) in tot.items():
    print(f"| {tel} | **all** | {n} | | {100*r5/n:.0f} | **{100*a5/n:.0f}** | {100*a10/n:.0f} | **{100*a20/n:.0f}** | | |")
EOF
