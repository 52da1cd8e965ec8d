#!/usr/bin/env bash
# The Python package's benchmarks (BENCHMARKS.md, "Python"): the release
# build of the native module staged on PYTHONPATH, in the tests' pinned
# environment (target/venv; `make test` makes it), alternated with the Rust
# figures it is compared with.
#
#     bash bench/python_bench.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
cargo build --release --quiet -p vib-runtime --example baseline
stage=target/python-release
rm -rf "$stage" && mkdir -p "$stage/vibc"
for f in python/vibc/*.py python/vibc/*.pyi python/vibc/py.typed; do ln -s "$PWD/$f" "$stage/vibc/"; done
ln -s "$PWD/target/release/lib_vibc.so" "$stage/vibc/_vibc.abi3.so"
py=target/venv/bin/python
export PYTHONPATH="$PWD/$stage"
"$py" -c 'import vibc, sys; assert "python-release" in vibc.__file__, vibc.__file__'
echo "== Model.simulate against Simulator::run (alternated, 3 rounds)"
for round in 1 2 3; do
  VIBC_BASELINE_SETUP=1 target/release/examples/baseline 200 | grep -E "Simulator::run|fixed cost"
  "$py" bench/python_bench.py overhead 200
done
echo "== 2,000-point sweep of Example 1 (stop 20 s, amplitude(mass.s, 5))"
for round in 1 2; do
  for t in 1 2; do
    target/release/vibc sweep examples/spring_mass_damper.vib --param source.f=0.5:2.5:40 \
      --param springDamper.d=60:150:50 --metric "amplitude(mass.s, 5)" --stop-time 20 --threads $t \
      --out /tmp/vibc-bench-sweep.csv --plot /tmp/vibc-bench-sweep.svg | head -1
  done
  "$py" bench/python_bench.py sweep
done
