#!/usr/bin/env bash
# Release build time and the hard-loop/inference benchmarks under three link-time settings.
#
#   scripts/measure_profiles.sh OUT [ROUNDS]
#
# For each setting (fat: lto="fat", codegen-units=1; thin: lto="thin", codegen-units=16;
# off: lto=false, codegen-units=16; all with the release profile's other keys) it builds
# `cargo build --release --workspace --bins` in a clean target directory OUT/target-SETTING
# (the time to a first demo on a new machine), then the same build again after touching one
# controller source (the edit-and-rerun time), then the control-step and inference benchmarks
# under the same setting (`cargo bench --profile release`). The benchmarks then run ROUNDS times
# (default 3), the settings taking turns in each round, so that the machine's drift falls on all
# of them alike. Results: OUT/build.tsv and OUT/bench.tsv (one line per benchmark, setting and
# round: criterion's median in ns), and the criterion logs. Nothing else may build meanwhile.
#
# Environment: BENCH_ARGS, extra criterion options for every benchmark run (for example
# "--warm-up-time 1 --measurement-time 3"); SKIP_BUILD=1 runs the benchmark rounds alone on the
# target directories and benches-SETTING.txt lists of an earlier run in OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: scripts/measure_profiles.sh OUT [ROUNDS]}
rounds=${2:-3}
mkdir -p "$out"
out=$(cd "$out" && pwd)
settings=(fat thin off)

env_for() {
    case $1 in
        fat) echo "fat 1" ;;
        thin) echo "thin 16" ;;
        off) echo "false 16" ;;
    esac
}

use() {
    local lto cgu
    read -r lto cgu < <(env_for "$1")
    export CARGO_PROFILE_RELEASE_LTO=$lto CARGO_PROFILE_RELEASE_CODEGEN_UNITS=$cgu
    export CARGO_TARGET_DIR=$out/target-$1
}

now() { date +%s.%N; }

if [ "${SKIP_BUILD:-0}" != 1 ]; then
printf 'setting\tclean_build_s\trebuild_after_touch_s\tvservo_bytes\tperception_bytes\trt_controller_bytes\n' >"$out/build.tsv"
for s in "${settings[@]}"; do
    use "$s"
    rm -rf "$CARGO_TARGET_DIR"
    t0=$(now)
    cargo build --release --workspace --bins 2>"$out/build-$s.log"
    t1=$(now)
    touch rt-controller/src/lib.rs
    cargo build --release --workspace --bins 2>>"$out/build-$s.log"
    t2=$(now)
    sizes=$(for b in vservo perception rt-controller; do stat -c %s "$CARGO_TARGET_DIR/release/$b"; done | paste -sd '\t')
    printf '%s\t%.0f\t%.0f\t%s\n' "$s" "$(echo "$t1 - $t0" | bc)" "$(echo "$t2 - $t1" | bc)" "$sizes" >>"$out/build.tsv"
    cargo bench --profile release --workspace --bench step --bench infer --no-run \
        --message-format=json 2>>"$out/build-$s.log" \
        | python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and "bench" in m["target"]["kind"]:
        print(m["target"]["name"], m["executable"])' >"$out/benches-$s.txt"
done
fi

printf 'benchmark\tsetting\tround\tmedian_ns\n' >"$out/bench.tsv"
for r in $(seq 1 "$rounds"); do
    for s in "${settings[@]}"; do
        use "$s"
        while read -r name exe; do
            # criterion writes its estimates under the target directory's criterion/ folder
            # shellcheck disable=SC2086 # BENCH_ARGS is a list of options
            (cd "$CARGO_TARGET_DIR" && "$exe" --bench --noplot ${BENCH_ARGS:-}) >"$out/bench-$name-$s-$r.log" 2>&1
            python3 - "$CARGO_TARGET_DIR/criterion" "$s" "$r" >>"$out/bench.tsv" <<'EOF'
import json, pathlib, sys
root, setting, rnd = pathlib.Path(sys.argv[1]), sys.argv[2], sys.argv[3]
for est in sorted(root.glob("**/new/estimates.json")):
    bench = json.loads((est.parent / "benchmark.json").read_text())["full_id"]
    median = json.loads(est.read_text())["median"]["point_estimate"]
    print(f"{bench}\t{setting}\t{rnd}\t{median:.1f}")
EOF
            rm -rf "$CARGO_TARGET_DIR/criterion"
        done <"$out/benches-$s.txt"
    done
done
echo "results: $out/build.tsv $out/bench.tsv"
