#!/usr/bin/env bash
# The README's demo command: installs lavapipe if no Vulkan driver is present, then runs the
# main job on the embedded demo scene.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-vulkan.sh
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
cargo build --release --locked --bin sccloc
bin="${CARGO_TARGET_DIR:-target}/release/sccloc"
"$bin" info
"$bin" demo "$@"
