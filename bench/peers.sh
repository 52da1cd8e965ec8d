#!/usr/bin/env bash
# vibc against its peers, whole processes, side by side (issue 20):
#
#  * the mass chain (examples/mass_chain.vib) to t = 1 at rtol 1e-6, atol
#    1e-8, writing m[1].s and m[N].s at 101 points: `vibc run` against
#    casadi's IDAS (peers/chain_casadi.py) and SciPy's LSODA
#    (peers/chain_scipy.py);
#  * ModelingToolkit's cascade (models/cascade.vib) compiled to its reduced
#    system: `vibc flatten --stage reduced` against Rumoca
#    (peers/cascade_rumoca.py).
#
# Each configuration runs ROUNDS times, the tools alternating; each line is
# one process's wall time and peak resident memory (/usr/bin/time). The
# chain's last m[N].s of the three must agree to 1e-6 relative, else the
# script fails: a fast wrong answer is no benchmark.
#
#   bash bench/peers.sh                          # builds target/release/vibc if needed
#   CHAIN="1000 10000 100000" CASCADE="100000 1000000" ROUNDS=3 bash bench/peers.sh
#
# The peers live in a virtual environment of their own, target/peers-venv,
# made from bench/peers/requirements.txt on first use (PyPI).
set -euo pipefail
cd "$(dirname "$0")/.."
VIBC=${VIBC:-target/release/vibc}
ROUNDS=${ROUNDS:-3}
CHAIN=${CHAIN:-"1000 10000"}
CASCADE=${CASCADE:-"100000 1000000"}
VENV=target/peers-venv
[ -x "$VIBC" ] || cargo build --release --quiet
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet -r bench/peers/requirements.txt
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
measure() { # label, command...
    local label=$1
    shift
    /usr/bin/time -f "%e %M" -o "$work/time" "$@" > /dev/null 2> "$work/err" || {
        cat "$work/err" >&2
        echo "$label failed" >&2
        exit 1
    }
    read -r wall kb < "$work/time"
    printf "%-34s %8.2f s %8.0f MiB\n" "$label" "$wall" "$((kb / 1024))"
}
last_value() { tail -n 1 "$1" | cut -d, -f3; }
for n in $CHAIN; do
    for r in $(seq "$ROUNDS"); do
        measure "chain N=$n vibc run" "$VIBC" run examples/mass_chain.vib --set "N=$n" --stop-time 1 \
            --vars "m[1].s,m[$n].s" --no-plot --out "$work/vibc.csv"
        measure "chain N=$n casadi IDAS" "$VENV/bin/python" bench/peers/chain_casadi.py "$n" "$work/casadi.csv"
        measure "chain N=$n SciPy LSODA" "$VENV/bin/python" bench/peers/chain_scipy.py "$n" "$work/scipy.csv"
    done
    "$VENV/bin/python" - "$(last_value "$work/vibc.csv")" "$(last_value "$work/casadi.csv")" \
        "$(last_value "$work/scipy.csv")" <<'PY'
import sys
vibc, casadi, scipy = map(float, sys.argv[1:])
for name, x in [("casadi", casadi), ("SciPy", scipy)]:
    if abs(vibc - x) > 1e-6 * max(abs(x), 1e-3):
        sys.exit(f"the last m[N].s differ: vibc {vibc!r}, {name} {x!r}")
print(f"  last m[N].s: vibc {vibc:.10g}, casadi {casadi:.10g}, SciPy {scipy:.10g}")
PY
done
for n in $CASCADE; do
    for r in $(seq "$ROUNDS"); do
        measure "cascade N=$n vibc flatten" "$VIBC" flatten bench/models/cascade.vib --set "N=$n" --stage reduced
        measure "cascade N=$n Rumoca" "$VENV/bin/python" bench/peers/cascade_rumoca.py "$n"
    done
done
