#!/usr/bin/env bash
# The whole set of MSL 4.0.0's Mechanics examples (Translational and
# Rotational, 31), each checked and run at its reference's settings
# (StopTime, Interval, Tolerance from ../shared/msl-reference), once with
# an empty cache of compiled C code (cold: Vehicle's tables compile MSL's
# C sources) and once with the cache that run left (warm). Prints the wall
# time of each pass and of Vehicle alone.
#
#   bash bench/msl_set.sh VIBC
#
# MODELICAPATH must name MSL 4.0.0; the references are looked up beside it
# (../msl-reference).
set -euo pipefail
vibc=$1
: "${MODELICAPATH:?set MODELICAPATH to MSL 4.0.0 (../shared/msl)}"
refs="$MODELICAPATH/../msl-reference/Modelica/Mechanics"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
export VIBC_CACHE_DIR="$work/cache"
# One folder per example (Rotational HeatLosses' has no CSV, only its
# settings).
examples=$(cd "$refs" && ls -d Translational/Examples/* Rotational/Examples/* | tr / .)
setting() { grep "^$2=" "$1/creation.txt" | sed 's/^[^=]*=//; s|//.*||; s/ //g'; }
pass() {
  local start end
  start=$(date +%s.%N)
  for e in $examples; do
    dir="$refs/${e//./\/}"
    args=()
    if [ -f "$dir/creation.txt" ]; then
      args=(--stop-time "$(setting "$dir" StopTime)" --interval "$(setting "$dir" Interval)" --tol "$(setting "$dir" Tolerance)")
    fi
    "$vibc" check "Modelica.Mechanics.$e" > /dev/null
    "$vibc" run "Modelica.Mechanics.$e" "${args[@]}" --no-plot --out "$work/out.csv" > /dev/null 2>&1 || echo "  $e: run failed"
  done
  end=$(date +%s.%N)
  echo "$1: $(echo "$end - $start" | bc) s for $(echo $examples | wc -w) examples"
}
vehicle() {
  local start end
  start=$(date +%s.%N)
  "$vibc" run Modelica.Mechanics.Translational.Examples.Vehicle --no-plot --out "$work/v.csv" > /dev/null 2>&1
  end=$(date +%s.%N)
  echo "Vehicle alone, $1: $(echo "$end - $start" | bc) s"
}
pass cold
pass warm
rm -rf "$VIBC_CACHE_DIR"
vehicle cold
vehicle warm
