#!/usr/bin/env bash
# Benchmark: `vibc flatten` on the mass chain of examples/mass_chain.vib
# (component arrays and `for` loops), N = 1,000 to 40,000 masses.
# STAGE=reduced measures text → reduced index-1 system (alias elimination,
# Pantelides, dummy derivatives, BLT, initialization) instead of text → flat.
# For each N: the number of flat equations, the best wall time of REPEAT
# runs (flat text written to a file), the time per mass, and that time
# relative to the smallest N (1.00 = perfectly linear).
# STARTS=free uses the chain without its `fixed = true` starts: the compiler
# then chooses which states to fix at their start values (all 2N here,
# warning W0401), which is the initialization's search for free states.
#
#   bash bench/flatten_chain.sh              # builds target/release/vibc if needed
#   REPEAT=5 SIZES="1000 20000" bash bench/flatten_chain.sh
#   STAGE=reduced STARTS=free SIZES="1000 2000 5000 10000 20000" bash bench/flatten_chain.sh
set -euo pipefail
cd "$(dirname "$0")/.."
VIBC=${VIBC:-target/release/vibc}
REPEAT=${REPEAT:-3}
SIZES=${SIZES:-"1000 2000 5000 10000 20000 40000"}
STAGE=${STAGE:-flat}
STARTS=${STARTS:-fixed}
[ -x "$VIBC" ] || cargo build --release --quiet
out=$(mktemp)
err=$(mktemp)
model=examples/mass_chain.vib
if [ "$STARTS" = free ]; then
    model=$(mktemp --suffix=.vib)
    sed 's/each s(start = 0, fixed = true), each v(start = 0, fixed = true)/each s(start = 0), each v(start = 0)/' examples/mass_chain.vib > "$model"
    if grep -q "fixed = true" "$model"; then echo "the chain still has fixed starts" >&2; exit 1; fi
fi
trap 'rm -f "$out" "$err"; [ "$model" = examples/mass_chain.vib ] || rm -f "$model"' EXIT
now() { date +%s%N; }
printf "%8s %10s %10s %12s %8s\n" N equations best_s us_per_mass ratio
base=""
for n in $SIZES; do
    best=""
    for _ in $(seq "$REPEAT"); do
        start=$(now)
        "$VIBC" flatten --stage "$STAGE" "$model" --set "N=$n" > "$out" 2> "$err"
        t=$(( $(now) - start ))
        if [ -z "$best" ] || [ "$t" -lt "$best" ]; then best=$t; fi
    done
    eqs=$("$VIBC" check "$model" --set "N=$n" 2> "$err" | sed -E 's/.*; ([0-9]+) equations for.*/\1/')
    [ -n "$base" ] || base=$(( best / n ))
    awk -v n="$n" -v e="$eqs" -v t="$best" -v b="$base" \
        'BEGIN { printf "%8d %10d %10.3f %12.2f %8.2f\n", n, e, t / 1e9, t / n / 1e3, (t / n) / b }'
done
