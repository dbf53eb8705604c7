#!/usr/bin/env bash
# The README's test command: installs lavapipe if no Vulkan driver is present, checks formatting
# and lints, then runs the whole test suite (GPU tests on the adapter found; they fail, not
# skip, without one).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-vulkan.sh
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
# Formatting and lints (rustup components; a toolchain without them says so and goes on).
if cargo fmt --version >/dev/null 2>&1; then cargo fmt --check; else echo "test.sh: rustfmt not installed; formatting not checked" >&2; fi
if cargo clippy --version >/dev/null 2>&1; then
  cargo clippy --release --locked --all-targets -- -D warnings
else
  echo "test.sh: clippy not installed; lints not checked" >&2
fi
cargo test --release --locked "$@"
