#!/usr/bin/env bash
# Hybrid runs with two vibc binaries, alternating, three runs each: the
# stick-slip chain (events per second), the noise source, and MSL's hybrid
# Mechanics examples at their reference settings. Prints wall time (s) and
# peak memory (KB) per run, from /usr/bin/time.
#
#   bash bench/hybrid_side_by_side.sh OLD_VIBC NEW_VIBC
#
# MODELICAPATH must name MSL 4.0.0 (../shared/msl in CI).
set -euo pipefail
old=$1 new=$2
: "${MODELICAPATH:?set MODELICAPATH to MSL 4.0.0 (../shared/msl)}"
root=$(cd "$(dirname "$0")/.." && pwd)
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
cat > "$out/noise.vib" <<'MODEL'
model NoiseRun
  Blocks.BandLimitedNoise noise(bandwidth = 500, noisePower = 0.02);
  Real x(start = 0, fixed = true);
equation
  0.05*der(x) = noise.y - x;
  annotation(experiment(StopTime = 10, Interval = 0.01));
end NoiseRun;
MODEL
runs=(
  "$root/bench/models/stick_slip_chain.vib"
  "$out/noise.vib"
  "Modelica.Mechanics.Rotational.Examples.CoupledClutches --tol 1e-6 --interval 0.0005"
  "Modelica.Mechanics.Rotational.Examples.LossyGearDemo1 --tol 1e-6 --interval 0.0005"
  "Modelica.Mechanics.Rotational.Examples.SimpleGearShift --tol 1e-6 --interval 0.005"
  "Modelica.Mechanics.Translational.Examples.HeatLosses --tol 1e-6 --interval 0.0005"
  "Modelica.Mechanics.Translational.Examples.Friction --tol 1e-6 --interval 0.0005"
  "Modelica.Mechanics.Rotational.Examples.LossyGearDemo2 --tol 1e-6 --interval 0.0005"
  "Modelica.Mechanics.Rotational.Examples.HeatLosses"
)
for run in "${runs[@]}"; do
  for i in 1 2 3; do
    for bin in "$old" "$new"; do
      # shellcheck disable=SC2086
      /usr/bin/time -f "%e %M" -o "$out/time" "$bin" run $run --no-plot --out "$out/r.csv" --stats \
        > "$out/err" 2>&1 && status=ok || status="failed: $(grep -o 'error\[E[0-9]*\]' "$out/err" | head -1)"
      events=$(grep -o 'events [0-9]*' "$out/err" | head -1 || true)
      echo "$(basename "${run%% *}") $(basename "$bin") ${events:-} $(tail -1 "$out/time") $status"
    done
  done
done
