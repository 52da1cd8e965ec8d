#!/usr/bin/env bash
# Benchmark: run-time function calls on the tape (the interpreter) against
# the same function inlined into the equations: N = 200 oscillators
# x_i'' = -(1 + i/N)·x_i, each acceleration a call of a two-input function,
# to t = 100. `Interpreted` calls `rateLoop` (a `for` loop: run by the
# interpreter, its Jacobian entries by the derivative built from its body);
# `Inlined` calls `rateInline` (one assignment: part of the equation).
# Prints the best wall time of REPEAT runs of each and the solver's counts.
#
#   bash bench/function_calls.sh     # builds target/release/vibc if needed
set -euo pipefail
cd "$(dirname "$0")/.."
VIBC=${VIBC:-target/release/vibc}
REPEAT=${REPEAT:-5}
[ -x "$VIBC" ] || cargo build --release --quiet
out=$(mktemp --suffix=.csv)
for model in Inlined Interpreted; do
    best=""
    for _ in $(seq "$REPEAT"); do
        t0=$(date +%s.%N)
        "$VIBC" run bench/models/function_calls.vib --model "FunctionCalls.$model" --no-plot --vars 'x[1]' --out "$out" --stats > /tmp/fc_stats.txt 2>&1
        t1=$(date +%s.%N)
        t=$(awk -v a="$t0" -v b="$t1" 'BEGIN { print b - a }')
        if [ -z "$best" ] || awk -v t="$t" -v b="$best" 'BEGIN { exit !(t < b) }'; then best=$t; fi
    done
    printf '%-12s best of %s: %.3f s   %s\n' "$model" "$REPEAT" "$best" "$(grep '^steps' /tmp/fc_stats.txt)"
done
rm -f "$out"
