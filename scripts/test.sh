#!/usr/bin/env bash
# The whole vservo test suite: format, lints, build, tests, benchmark build.
# Says in one line what is missing when the toolchain is not there.
set -euo pipefail
cd "$(dirname "$0")/.."

need_cmd() { command -v "$1" >/dev/null 2>&1; }

if ! need_cmd cargo; then
    echo "missing: a Rust toolchain (cargo) — install Rust 1.95 with rustup" >&2
    exit 1
fi

# Nothing beyond the Rust toolchain is needed today: iceoryx2 needs no system library, tract is
# pure Rust, the perception tests use recorded onnxruntime/PyTorch fixtures, and the multi-process
# tests start this workspace's own binaries. (SOEM's cmake/libclang-dev are needed only with
# hal's `ethercat` feature, which the suite does not build.)

export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
set -x
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
# The multi-process tests start the real binaries: build them first.
cargo build --workspace --bins
cargo test --workspace
cargo bench --workspace --no-run
