#!/usr/bin/env bash
# Coverage-guided fuzzing of every parser that sees outside bytes: one
# cargo-fuzz target per body in fuzz/src/lib.rs (Bottles, wire messages,
# the socket's message reader and hellos, images, MJPEG, name-server
# replies, gaze messages, trace lines and files, config files). Builds the
# targets, runs each for exactly RUNS inputs starting from its seed corpus,
# and prints per target the executions done, exec/s, wall time, the
# coverage libFuzzer last reported (cov: edges) and whether it crashed.
#
#   nice -n 19 fuzz/run.sh [RUNS]                      # RUNS: 1000000 by default
#   FUZZ_TARGETS="bottle image" fuzz/run.sh 10000      # some targets only
#   FUZZ_SANITIZER=none fuzz/run.sh                    # without AddressSanitizer
#   FUZZ_KEEP_GOING=1 FUZZ_TARGETS=mjpeg_stream fuzz/run.sh  # past crashes (below)
#
# Needs a nightly toolchain (`rustup toolchain install nightly`) and
# cargo-fuzz (`cargo install cargo-fuzz`); the project itself builds on
# stable. The first build compiles the whole dependency tree (wgpu and all)
# with coverage instrumentation. Not for CI's time budget: CI runs each
# target's committed corpus once (tests/yarp/fuzz_corpus.rs).
#
# The committed corpus fuzz/corpus/NAME/ is only read; what the fuzzer finds
# goes to fuzz/target/corpus-work/NAME/ (ignored), crashes to
# fuzz/artifacts/NAME/, logs to fuzz/target/logs/NAME.log. Reproduce a crash
# with `cargo +nightly fuzz run -O -a NAME fuzz/artifacts/NAME/crash-...`,
# and keep it as a regression by copying it into fuzz/corpus/NAME/ once
# fixed. What was found is minimised into the committed corpus as
# docs/fuzzing.md says. Exits non-zero when any target crashed.
set -euo pipefail

runs=${1:-1000000}
cd "$(dirname "$0")"

sanitizer=${FUZZ_SANITIZER:-address}
# Release, with debug assertions and overflow checks: an overflow in a
# parser is a finding, as it would be a panic in a debug build.
build_flags=(-O -a -s "$sanitizer")

if [ -n "${FUZZ_TARGETS:-}" ]; then
    read -r -a targets <<<"$FUZZ_TARGETS"
else
    targets=()
    for f in fuzz_targets/*.rs; do
        targets+=("$(basename "$f" .rs)")
    done
fi

# The longest input per target: larger than every seed, small enough that
# the slow parsers (JPEG decoding, config merging) reach RUNS in minutes.
max_len() {
    case $1 in
    config_json | trace_file) echo 8192 ;;
    mjpeg_stream | jpeg_comment) echo 4096 ;;
    *) echo 2048 ;;
    esac
}

build_start=$(date +%s)
cargo +nightly fuzz build "${build_flags[@]}" >&2
echo "built ${#targets[@]} targets in $(($(date +%s) - build_start)) s (sanitizer: $sanitizer)" >&2
# Run the binaries just built rather than `cargo fuzz run`, which rebuilds
# whenever a source changed meanwhile: every target then runs the same
# code, and its wall time is its fuzzing only.
bin=target/$(rustc +nightly -vV | sed -n 's/^host: //p')/release
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_odr_violation=0}

# FUZZ_KEEP_GOING=1: go on past crashes (libFuzzer's fork mode, one child
# at a time) until RUNS inputs in all, to reach RUNS on a target with a
# known crash that cannot be fixed here; each crash still leaves its input
# in fuzz/artifacts/NAME/.
keep_going=()
if [ "${FUZZ_KEEP_GOING:-0}" = 1 ]; then
    keep_going=(-fork=1 -ignore_crashes=1)
fi

mkdir -p target/logs
results=()
crashed=0
for t in "${targets[@]}"; do
    work=target/corpus-work/$t
    mkdir -p "$work" "artifacts/$t"
    log=target/logs/$t.log
    start=$(date +%s)
    status=ok
    if ! "$bin/$t" "${keep_going[@]}" -runs="$runs" -max_len="$(max_len "$t")" \
        -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 \
        -artifact_prefix="artifacts/$t/" "$work" "corpus/$t" >"$log" 2>&1; then
        status=CRASH
        crashed=1
    fi
    wall=$(($(date +%s) - start))
    stat() { sed -n "s/^stat::$1: *//p" "$log" | tail -n 1; }
    execs=$(stat number_of_executed_units)
    rate=$(stat average_exec_per_sec)
    # The edges covered, as libFuzzer's last status line reports them.
    cov=$(grep -oE 'cov: [0-9]+' "$log" | tail -n 1 | cut -d' ' -f2 || true)
    if [ ${#keep_going[@]} -gt 0 ]; then
        # The fork-mode parent's last status line: "#N: ... crash: A/B/C ...".
        last=$(grep -E '^#[0-9]+: ' "$log" | tail -n 1)
        execs=$(sed -E 's/^#([0-9]+):.*/\1/' <<<"$last")
        rate=$((${execs:-0} / (wall > 0 ? wall : 1)))
        crashes=$(sed -nE 's#.*oom/timeout/crash: [0-9]+/[0-9]+/([0-9]+).*#\1#p' <<<"$last")
        if [ "${crashes:-0}" != 0 ]; then
            status=CRASH
            crashed=1
        fi
        [ "$status" = CRASH ] && status="CRASH (${crashes:-?} crashes, inputs in artifacts/$t/)"
    elif [ "$status" = CRASH ]; then
        status="CRASH ($(grep -m1 -o "artifacts/$t/[^ ]*" "$log" || echo "see $log"))"
    fi
    line=$(printf '%-20s %12s %9s %7s %6s  %s' "$t" "${execs:-?}" "${rate:-?}" "$wall" "${cov:-?}" "$status")
    echo "$line" >&2
    results+=("$line")
done

printf '%-20s %12s %9s %7s %6s  %s\n' target executions exec/s wall_s cov result
printf '%s\n' "${results[@]}"
exit "$crashed"
