#!/usr/bin/env bash
# The fixed cost of a small model's whole process (issue 20): `vibc run` of
# Example 1 writing mass.s and mass.v, against runtime/examples/
# baseline_process.rs — the same model hand-written for the same IDA, the
# same options and the same CSV writer, compiling nothing. RUNS processes
# of each, alternating; the medians and their ratio. Also `vibc run`
# writing every variable (the default), which the aim covers too. The two
# CSVs' last rows must agree to 1e-8 relative, else the script fails.
#
#   bash bench/fixed_cost.sh            # builds the release binaries if needed
#   RUNS=50 bash bench/fixed_cost.sh
#   BEFORE=/path/to/older/vibc bash bench/fixed_cost.sh   # and an older build, alternated too
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-30}
VIBC=${VIBC:-target/release/vibc}
BASELINE=target/release/examples/baseline_process
[ -x "$VIBC" ] || cargo build --release --quiet --bin vibc
[ -x "$BASELINE" ] || cargo build --release --quiet -p vib-runtime --example baseline_process
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
model=examples/spring_mass_damper.vib
ms() { # command... → wall milliseconds of one process
    local start end
    start=$(date +%s%N)
    "$@" > /dev/null 2>&1
    end=$(date +%s%N)
    echo $(((end - start) / 1000))
}
: > "$work/vibc" && : > "$work/base" && : > "$work/all" && : > "$work/before"
for _ in $(seq "$RUNS"); do
    if [ -n "${BEFORE:-}" ]; then
        ms "$BEFORE" run "$model" --vars mass.s,mass.v --no-plot --out "$work/before.csv" >> "$work/before"
    fi
    ms "$VIBC" run "$model" --vars mass.s,mass.v --no-plot --out "$work/vibc.csv" >> "$work/vibc"
    ms "$BASELINE" "$work/base.csv" >> "$work/base"
    ms "$VIBC" run "$model" --no-plot --out "$work/all.csv" >> "$work/all"
done
python3 - "$work" "$RUNS" <<'PY'
import statistics, sys
work, runs = sys.argv[1], sys.argv[2]
last = lambda f: [float(x) for x in open(f"{work}/{f}").read().split()[-1].split(",")]
a, b = last("vibc.csv"), last("base.csv")
if any(abs(x - y) > 1e-8 * max(abs(y), 1e-3) for x, y in zip(a, b)):
    sys.exit(f"the last rows differ: vibc {a}, baseline {b}")
times = {k: [int(x) for x in open(f"{work}/{k}").read().split()] for k in ("vibc", "base", "all", "before")}
med = {k: statistics.median(t) / 1000 for k, t in times.items() if t}
print(f"Example 1, whole process, median of {runs} alternating runs:")
print(f"  hand-written IDA program (baseline_process)  {med['base']:7.2f} ms")
print(f"  vibc run --vars mass.s,mass.v --no-plot      {med['vibc']:7.2f} ms   ratio {med['vibc'] / med['base']:.2f}")
print(f"  vibc run --no-plot (every variable)          {med['all']:7.2f} ms")
if "before" in med:
    print(f"  the older vibc (BEFORE), --vars as above     {med['before']:7.2f} ms   ratio {med['before'] / med['base']:.2f}")
PY
