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

# System packages: SOEM (the EtherCAT master, built by ethercat-soem-sys for the EtherCAT tests
# and rt-controller's `ethercat` feature) needs cmake and libclang-dev; the EtherCAT tests put a
# veth pair in a network namespace with iproute2's `ip`. Installed with apt-get when missing.
# Nothing else: iceoryx2 needs no system library, tract is pure Rust, the perception tests use
# recorded onnxruntime/PyTorch fixtures, and the multi-process tests start this workspace's
# own binaries. onnxruntime, perception's second runtime, is loaded at run time from the PyPI
# wheel: installed into .venv below when PyPI answers (its tests then must run), else they skip.
missing=()
need_cmd cmake || missing+=(cmake)
compgen -G "/usr/lib/llvm-*/lib/libclang.so" >/dev/null || missing+=(libclang-dev)
need_cmd ip || missing+=(iproute2)
if [ ${#missing[@]} -gt 0 ]; then
    if need_cmd apt-get && [ "$(id -u)" = 0 ]; then
        echo "installing ${missing[*]} (apt-get)" >&2
        DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null \
            || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >/dev/null; } \
            || { echo "missing: ${missing[*]} (apt-get install failed)" >&2; exit 1; }
    else
        echo "missing: ${missing[*]} — install them (Debian: apt-get install ${missing[*]})" >&2
        exit 1
    fi
fi
# The EtherCAT tests need a network namespace (root). Where one can be made they must run.
probe="vservo-probe-$$"
if ip netns add "$probe" 2>/dev/null; then
    ip netns del "$probe"
    export VSERVO_REQUIRE_ETHERCAT=1
else
    echo "note: no network namespaces here (needs root): the EtherCAT veth tests will skip" >&2
fi

if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv 2>/dev/null || true
fi
if [ -x .venv/bin/python ] && { .venv/bin/python -c "import onnxruntime" 2>/dev/null \
    || .venv/bin/pip install -q "onnxruntime==1.32.0" "numpy==2.4.6" >/dev/null 2>&1; }; then
    export VSERVO_REQUIRE_ONNXRUNTIME=1
else
    echo "note: no onnxruntime wheel (python3 -m venv .venv && .venv/bin/pip install onnxruntime): its runtime's tests will skip" >&2
fi

export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-never}"
set -x
cargo fmt --all -- --check
cargo clippy --workspace --all-targets -- -D warnings
cargo clippy -p rt-controller --features ethercat,can --bins -- -D warnings
cargo clippy -p hal --features socketcan --all-targets -- -D warnings
cargo clippy -p perception -p vservo --features onnxruntime --all-targets -- -D warnings
cargo clippy -p vservo --features ethercat --bins -- -D warnings
# The multi-process tests start the real binaries: build them first, rt-controller with its
# EtherCAT backend for tests/ethercat_processes.rs and its CAN F/T link (the same features for
# the tests, or cargo would rebuild the binary without them), perception with its second runtime,
# the launcher with SOEM for `vservo ethercat scan`.
features=rt-controller/ethercat,rt-controller/can,perception/onnxruntime,vservo/ethercat
cargo build --workspace --bins --features "$features"
cargo test --workspace --features "$features"
# Every benchmark once, in criterion's test mode (a broken set-up fails here, not only when
# someone measures); the EtherCAT exchange bench skips without a network namespace.
cargo bench --workspace -- --test
