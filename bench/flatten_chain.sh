#!/usr/bin/env bash
# Benchmark: `vibc flatten` on the mass chain of examples/mass_chain.vib
# (component arrays and `for` loops), N = 1,000 to 40,000 masses.
# STAGE=reduced measures text → reduced index-1 system (alias elimination,
# Pantelides, dummy derivatives, BLT, initialization) instead of text → flat.
# For each N: the number of flat equations, the best wall time of REPEAT
# runs (flat text written to a file), the time per mass, and that time
# relative to the smallest N (1.00 = perfectly linear).
#
#   bash bench/flatten_chain.sh              # builds target/release/vibc if needed
#   REPEAT=5 SIZES="1000 20000" bash bench/flatten_chain.sh
set -euo pipefail
cd "$(dirname "$0")/.."
VIBC=${VIBC:-target/release/vibc}
REPEAT=${REPEAT:-3}
SIZES=${SIZES:-"1000 2000 5000 10000 20000 40000"}
STAGE=${STAGE:-flat}
[ -x "$VIBC" ] || cargo build --release --quiet
out=$(mktemp)
trap 'rm -f "$out"' EXIT
now() { date +%s%N; }
printf "%8s %10s %10s %12s %8s\n" N equations best_s us_per_mass ratio
base=""
for n in $SIZES; do
    best=""
    for _ in $(seq "$REPEAT"); do
        start=$(now)
        "$VIBC" flatten --stage "$STAGE" examples/mass_chain.vib --set "N=$n" > "$out"
        t=$(( $(now) - start ))
        if [ -z "$best" ] || [ "$t" -lt "$best" ]; then best=$t; fi
    done
    eqs=$("$VIBC" check examples/mass_chain.vib --set "N=$n" | sed -E 's/.*; ([0-9]+) equations for.*/\1/')
    [ -n "$base" ] || base=$(( best / n ))
    awk -v n="$n" -v e="$eqs" -v t="$best" -v b="$base" \
        'BEGIN { printf "%8d %10d %10.3f %12.2f %8.2f\n", n, e, t / 1e9, t / n / 1e3, (t / n) / b }'
done
