#!/usr/bin/env bash
# Runs fuzz targets under libFuzzer (cargo-fuzz, nightly toolchain, AddressSanitizer):
#
#   scripts/fuzz.sh TARGET [RUNS]     one target, RUNS executions (default 10000000)
#   scripts/fuzz.sh all [RUNS]        every target in turn
#
# Each run starts from a fresh copy of the committed corpus in target/fuzz-corpus/TARGET
# (what libFuzzer adds stays out of the repository), with -seed=1, and prints libFuzzer's
# final statistics (executions, exec/s). Every crash, OOM or timeout input is copied into
# fuzz/regressions/TARGET/, where `cargo test -p viwo-fuzz` replays it from then on.
#
# libFuzzer stops at the first crash. FUZZ_KEEP_GOING=1 runs in fork mode instead
# (-fork=1 -ignore_crashes=1 -ignore_ooms=1 -ignore_timeouts=1): every crash is kept and
# the run goes on to RUNS executions, for a target with a known open crash.
# cargo-fuzz is installed (cargo install --locked) when missing.
set -euo pipefail
cd "$(dirname "$0")/.."

targets=(hi226 stm32_serial can_frames log_reader map_db config slam_frames bus_samples)
usage() {
    echo "usage: $0 TARGET|all [RUNS]   targets: ${targets[*]}" >&2
    exit 2
}
[ $# -ge 1 ] && [ $# -le 2 ] || usage
runs="${2:-10000000}"
[[ "$runs" =~ ^[0-9]+$ ]] || usage
if [ "$1" = all ]; then
    selected=("${targets[@]}")
else
    selected=()
    for t in "${targets[@]}"; do
        [ "$t" = "$1" ] && selected=("$t")
    done
    [ ${#selected[@]} -eq 1 ] || usage
fi

export PATH="$HOME/.cargo/bin:$PATH"
if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "==> installing cargo-fuzz"
    cargo install cargo-fuzz --locked
fi
if ! cargo +nightly --version >/dev/null 2>&1; then
    echo "$0: the nightly toolchain is needed (rustup toolchain install nightly)" >&2
    exit 1
fi

fuzz_dir=fuzz/libfuzzer
echo "==> building the fuzz targets (nightly, AddressSanitizer)"
cargo +nightly fuzz build --fuzz-dir "$fuzz_dir"

extra=()
if [ "${FUZZ_KEEP_GOING:-0}" = 1 ]; then
    extra=(-fork=1 -ignore_crashes=1 -ignore_ooms=1 -ignore_timeouts=1)
fi

summary=()
failed=0
for t in "${selected[@]}"; do
    corpus="target/fuzz-corpus/$t"
    artifacts="$fuzz_dir/artifacts/$t"
    log="target/fuzz-logs/$t.log"
    rm -rf "$corpus" "$artifacts"
    mkdir -p "$corpus" "$artifacts" "$(dirname "$log")"
    cp fuzz/corpus/"$t"/* "$corpus"/
    echo "==> $t: $runs runs from $(ls "$corpus" | wc -l) corpus files (log: $log)"
    set +e
    cargo +nightly fuzz run --fuzz-dir "$fuzz_dir" "$t" "$corpus" -- \
        -runs="$runs" -seed=1 -timeout=10 -print_final_stats=1 "${extra[@]}" >"$log" 2>&1
    status=$?
    set -e
    # The last status line (`#N DONE ...` / `Done N runs in S second(s)`) and the stats.
    grep -E '^#[0-9]+.*(DONE|exec/s)|^Done [0-9]+ runs|^stat::|^INFO: (exiting|fuzzed for)' "$log" | tail -8 || true
    execs=$(grep -E '^stat::number_of_executed_units' "$log" | awk '{print $2}' | tail -1 || true)
    rate=$(grep -E '^stat::average_exec_per_sec' "$log" | awk '{print $2}' | tail -1 || true)
    if [ -z "$execs" ]; then
        # Fork mode prints no final stats: its last `#N: ... time: Ts ...` line (its
        # `exec/s` is the latest job's; the average is N / T).
        last=$(grep -E '^#[0-9]+: ' "$log" | tail -1 || true)
        execs=$(echo "$last" | sed -E 's/^#([0-9]+):.*/\1/')
        secs=$(echo "$last" | sed -nE 's/.* time: ([0-9]+)s.*/\1/p')
        if [ -n "$execs" ] && [ -n "$secs" ] && [ "$secs" -gt 0 ]; then
            rate=$((execs / secs))
        fi
    fi
    crashes=0
    for f in "$artifacts"/*; do
        [ -f "$f" ] || continue
        mkdir -p "fuzz/regressions/$t"
        cp "$f" "fuzz/regressions/$t/"
        crashes=$((crashes + 1))
    done
    if [ "$crashes" -gt 0 ]; then
        echo "$t: $crashes crash input(s) copied into fuzz/regressions/$t/ (details in $log)"
        failed=1
    elif [ "$status" -ne 0 ]; then
        echo "$t: libFuzzer exited with $status (see $log)"
        failed=1
    fi
    summary+=("$t: executions ${execs:-?}, exec/s ${rate:-?}, crashes $crashes")
done

echo
echo "==> summary (commit $(git rev-parse --short HEAD 2>/dev/null || echo '?'), $(date -u +%Y-%m-%d))"
printf '%s\n' "${summary[@]}"
exit "$failed"
