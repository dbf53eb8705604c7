#!/usr/bin/env bash
# The README's test command: installs lavapipe if no Vulkan driver is present, checks formatting
# and lints, then runs the whole test suite (GPU tests on the adapter found; they fail, not
# skip, without one).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-vulkan.sh
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
cargo fmt --check
cargo clippy --release --locked --all-targets -- -D warnings
cargo test --release --locked "$@"
