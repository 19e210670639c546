#!/usr/bin/env bash
# The whole vservo test suite: format, lints, build, tests, benchmark build.
# Installs what it needs (Debian packages) when run as root; otherwise says in one line what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

need_cmd() { command -v "$1" >/dev/null 2>&1; }

if ! need_cmd cargo; then
    echo "missing: a Rust toolchain (cargo) — install Rust 1.95 with rustup" >&2
    exit 1
fi

# System packages: iproute2 (network namespaces for the EtherCAT emulator tests).
missing_pkgs=()
need_cmd ip || missing_pkgs+=(iproute2)
if ((${#missing_pkgs[@]})); then
    if [ "$(id -u)" = 0 ] && need_cmd apt-get; then
        echo "installing ${missing_pkgs[*]}"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing_pkgs[@]}" >/dev/null
    else
        echo "missing: Debian packages ${missing_pkgs[*]} (run as root, or: sudo apt-get install ${missing_pkgs[*]})" >&2
        exit 1
    fi
fi

export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
set -x
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
# The multi-process tests start the real binaries: build them first.
cargo build --workspace --bins
cargo test --workspace
cargo bench --workspace --no-run
