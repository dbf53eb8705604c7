#!/usr/bin/env bash
# The development accuracy suite: scenes from every mmim pair, each in four telemetry variants,
# `sccloc eval` under several run seeds, one markdown table (mean of the seeds and their spread).
#
#   scripts/eval-suite.sh [OUT]                      (OUT default: target/eval-suite)
#   PAIRS="OO2 MO3 DN1" QUERIES=8 scripts/eval-suite.sh /tmp/suite      (a quick subset)
#
# Scenes (`sccloc simulate`, cached in OUT/scenes and rebuilt only when their settings change):
# QUERIES (24) frames of 640×512 px, 100–350 m above the view centre, pitch −90…−60°, synthetic
# DSM, SCENE_SEED (11); the map GSD of each pair is chosen so its shorter side spans MAP_SIDE_M
# (640 m: larger than the 600 m search area), at least 0.5 m/px. Variants (VARIANTS picks some):
#   exact   the true telemetry
#   h10p1   heading ±10°, pitch ±1°, height ±5 %
#   h10p3   heading ±10°, pitch ±3°, height ±5 %
#   h20     heading ±20° (a poor compass)
# The variants of one pair share their poses (the simulator draws errors from their own stream).
# Every scene is evaluated with `sccloc eval --seed K` for K in SEEDS ("0 1 2"), the paper's
# defaults (weight-free backends, Top-5) plus EVAL_ARGS. The table (printed and written to
# OUT/suite.md): per variant the mean over seeds of Acc@5/10/20 and the median error pooled over
# all scenes, the spread (max − min over seeds, points), and the telemetry-pitch ceiling: the
# share of queries whose rendered pitch error alone, kept by the estimate, moves the camera by
# at most 5/10/20 m (h·|tan o − tan o'|, o and o' the true and the telemetry off-nadir angle,
# h the true height above the view centre).
#
# PAIRS: pair names (OO2) or folders; default every pair under MMIM (../shared/data/mmim
# next to the checkout if present, else data/mmim). Another binary: SCCLOC_BIN (and SIM_BIN for
# `simulate`, default the same; one older than `--map-res` can evaluate cached scenes). SCENES: the
# scene cache (default OUT/scenes; share one between runs that compare binaries). EVAL_REUSE=1
# keeps an evaluation whose summary.json says it is complete instead of running it again.
# SCENES_ONLY=1 builds the scenes and stops.
set -euo pipefail
case "${1:-}" in -h | --help) sed -n 2,33p "$0"; exit 0 ;; esac
here="$(cd "$(dirname "$0")/.." && pwd)"
out=${1:-$here/target/eval-suite}
target_dir="${CARGO_TARGET_DIR:-target}"
case "$target_dir" in /*) ;; *) target_dir="$here/$target_dir" ;; esac
bin="${SCCLOC_BIN:-$target_dir/release/sccloc}"
sim_bin="${SIM_BIN:-$bin}"
# The checkout's own binary is built (a no-op when up to date) so a stale one is never measured.
[ -n "${SCCLOC_BIN:-}" ] || (cd "$here" && cargo build --release --locked --bin sccloc)
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

if [ -z "${MMIM:-}" ]; then
    if [ -d "$here/../shared/data/mmim" ]; then MMIM="$here/../shared/data/mmim"; else MMIM="$here/data/mmim"; fi
fi
queries=${QUERIES:-24}
seeds=${SEEDS:-0 1 2}
variants=${VARIANTS:-exact h10p1 h10p3 h20}
scene_seed=${SCENE_SEED:-11}
map_side=${MAP_SIDE_M:-640}
scenes=${SCENES:-$out/scenes}

pair_dirs=()
if [ -n "${PAIRS:-}" ]; then
    for p in $PAIRS; do
        if [ -d "$p" ]; then pair_dirs+=("$p"); continue; fi
        found=$(find "$MMIM" -mindepth 2 -maxdepth 2 -type d -name "$p" | head -1)
        [ -n "$found" ] || { echo "eval-suite: no pair $p under $MMIM" >&2; exit 2; }
        pair_dirs+=("$found")
    done
else
    while IFS= read -r d; do pair_dirs+=("$(dirname "$d")"); done < <(find "$MMIM" -mindepth 3 -maxdepth 3 -name gt.json | sort)
fi
# Canonical paths, so the cached scenes' settings compare equal however the pairs were named.
for i in "${!pair_dirs[@]}"; do pair_dirs[i]=$(cd "${pair_dirs[i]}" && pwd -P); done
[ ${#pair_dirs[@]} -gt 0 ] || { echo "eval-suite: no pairs under $MMIM" >&2; exit 2; }

variant_args() {
    case "$1" in
        exact) echo "" ;;
        h10p1) echo "--yaw-error 10 --pitch-error 1 --height-error-percent 5" ;;
        h10p3) echo "--yaw-error 10 --pitch-error 3 --height-error-percent 5" ;;
        h20) echo "--yaw-error 20" ;;
        *) echo "eval-suite: unknown variant $1 (exact, h10p1, h10p3, h20)" >&2; return 2 ;;
    esac
}

# Map resolution for a pair: its shorter side spans map_side metres, at least 0.5 m/px.
map_res() {
    python3 - "$1" "$map_side" <<'EOF'
import struct, sys, json, os
d, side = sys.argv[1], float(sys.argv[2])
gt = json.load(open(os.path.join(d, "gt.json")))
# The map is the optical side (the fixed one when both are).
f = "fixed.png" if any(k in gt["fixed_modality"].lower() for k in ("optical", "visible")) else "moving.png"
w, h = struct.unpack(">II", open(os.path.join(d, f), "rb").read(24)[16:24])
print(f"{max(0.5, side / min(w, h)):.4f}")
EOF
}

mkdir -p "$out"
t0=$(date +%s)
for pair in "${pair_dirs[@]}"; do
    name=$(basename "$pair")
    res=$(map_res "$pair")
    for v in $variants; do
        errs=$(variant_args "$v")
        scene="$scenes/$v/$name"
        args="--pair $pair --region sim --queries $queries --width 640 --height 512 --rel-height 100,350 --pitch=-90,-60 --seed $scene_seed --map-res $res $errs"
        if [ ! -f "$scene/suite-args.txt" ] || [ "$(cat "$scene/suite-args.txt")" != "$args" ]; then
            rm -rf "$scene"
            # shellcheck disable=SC2086
            if ! "$sim_bin" simulate $args --out "$scene" >/dev/null; then
                echo "eval-suite: no scene from $pair (see the error above); skipped" >&2
                continue
            fi
            echo "$args" >"$scene/suite-args.txt"
        fi
        [ "${SCENES_ONLY:-0}" = 1 ] && continue
        for k in $seeds; do
            ev="$out/eval/$v/$name/seed$k"
            if [ "${EVAL_REUSE:-0}" = 1 ] && grep -q '"complete": true' "$ev/summary.json" 2>/dev/null; then continue; fi
            # Exit 1 (some queries failed, the run complete) is a result for the table.
            rc=0
            # shellcheck disable=SC2086
            "$bin" eval --root "$scene" --region sim --out "$ev" --force --quiet --seed "$k" ${EVAL_ARGS:-} >/dev/null || rc=$?
            [ "$rc" -le 1 ] || exit "$rc"
        done
    done
done
elapsed=$(($(date +%s) - t0))
[ "${SCENES_ONLY:-0}" = 1 ] && exit 0

python3 - "$out" "$scenes" "$elapsed" "$seeds" "$variants" "${pair_dirs[@]}" <<'EOF' | tee "$out/suite.md"
import json, math, os, sys
out, scenes, elapsed, seeds, variants = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4].split(), sys.argv[5].split()
pairs = [os.path.basename(p) for p in sys.argv[6:]]
FAIL_M = 1000.0  # failures count at 1000 m (docs: evaluation)
LABEL = {"exact": "exact", "h10p1": "heading ±10°, pitch ±1°, height ±5 %",
         "h10p3": "heading ±10°, pitch ±3°, height ±5 %", "h20": "heading ±20°"}

def errors(path):
    e = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line:
                r = json.loads(line)
                e.append(r["error_m"] if r.get("error_m") is not None else FAIL_M)
    return e

def median(v):
    v = sorted(v)
    n = len(v)
    return float("nan") if n == 0 else (v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2]))

def ceiling(v):
    d = []
    for p in pairs:
        t = f"{scenes}/{v}/{p}/GroundTruth/test_sim.json"
        if not os.path.exists(t):
            continue
        for r in json.load(open(t)):
            o = math.radians(90.0 + r["pitch"])
            o2 = math.radians(90.0 + r["pitch"] + r["pitch_error"])
            d.append(r["rel_height"] * abs(math.tan(o) - math.tan(o2)))
    return [100.0 * sum(x <= R for x in d) / len(d) if d else float("nan") for R in (5, 10, 20)]

print(f"Scenes: {len(pairs)} pairs ({' '.join(pairs)}); seeds {' '.join(seeds)}; {elapsed} s wall for the runs that were not cached.")
print()
print("| telemetry | queries | Acc@5 % | Acc@10 % | Acc@20 % | spread @5/@10/@20 (points) | median m | failures | pitch ceiling @5/@10/@20 % |")
print("|---|---|---|---|---|---|---|---|---|")
for v in variants:
    per_seed = []
    for k in seeds:
        errs, fails = [], 0
        for p in pairs:
            res = f"{out}/eval/{v}/{p}/seed{k}/results.jsonl"
            if os.path.exists(res):
                e = errors(res)
                errs += e
                fails += sum(x >= FAIL_M for x in e)
        if errs:
            n = len(errs)
            per_seed.append(([100.0 * sum(x <= R for x in errs) / n for R in (5, 10, 20)], median(errs), fails, n))
    if not per_seed:
        continue
    acc = [[s[0][i] for s in per_seed] for i in range(3)]
    mean = [sum(a) / len(a) for a in acc]
    spread = [max(a) - min(a) for a in acc]
    med = sum(s[1] for s in per_seed) / len(per_seed)
    fails = sum(s[2] for s in per_seed) / len(per_seed)
    n = per_seed[0][3]
    c = ceiling(v)
    print(f"| {LABEL.get(v, v)} | {n} × {len(per_seed)} seeds | {mean[0]:.1f} | {mean[1]:.1f} | {mean[2]:.1f} | "
          f"{spread[0]:.1f} / {spread[1]:.1f} / {spread[2]:.1f} | {med:.2f} | {fails:.1f} | {c[0]:.0f} / {c[1]:.0f} / {c[2]:.0f} |")
EOF
