#!/usr/bin/env bash
# The main job: build the release binaries and run `vservo demo` on embedded defaults.
# Extra arguments go to `vservo demo` (see `vservo demo --help`).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --workspace --bins
exec ./target/release/vservo demo "$@"
