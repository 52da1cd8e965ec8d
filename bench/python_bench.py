"""Benchmarks of the Python package (BENCHMARKS.md, "Python"): the cost of
`Model.simulate` over the Rust call, and sweep throughput locally and on a
two-worker Dask LocalCluster. Run by bench/python_bench.sh, which builds
the release module and stages it on PYTHONPATH.

    python bench/python_bench.py overhead [REPEAT]
    python bench/python_bench.py sweep
"""

import sys
import time
from pathlib import Path

import numpy as np

import vibc

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE1 = ROOT / "examples" / "spring_mass_damper.vib"


def best_of(repeat, call):
    best = float("inf")
    for _ in range(repeat):
        started = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - started)
    return best


def overhead(repeat):
    # The same experiments as runtime/examples/baseline.rs with
    # VIBC_BASELINE_SETUP=1: the whole run (0-10 s, 1,001 points of
    # mass.s) and a run to t = 1 ms (two points).
    model = vibc.compile(EXAMPLE1)
    full = best_of(repeat, lambda: model.simulate(vars=["mass.s"]))
    short = best_of(repeat, lambda: model.simulate(stop_time=1e-3, interval=1e-3, vars=["mass.s"]))
    print(f"python Model.simulate, best of {repeat}: whole run {full * 1e3:.3f} ms, run to t = 1 ms {short * 1e3:.4f} ms")


GRID = {"source.f": np.linspace(0.5, 2.5, 40), "springDamper.d": np.linspace(60, 150, 50)}
METRICS = ["amplitude(mass.s, 5)"]


def sweep():
    from distributed import Client, LocalCluster

    model = vibc.compile(EXAMPLE1)
    runs = 2000
    for threads in (1, 2):
        started = time.perf_counter()
        model.sweep(GRID, METRICS, stop_time=20, threads=threads, progress=False)
        wall = time.perf_counter() - started
        print(f"python local, {threads} thread(s): {wall:.3f} s, {runs / wall:.0f} runs/s")
    with LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None) as cluster, \
            Client(cluster) as client:
        model.sweep({"source.f": [1.0]}, METRICS, stop_time=20, client=client, progress=False)  # warm the workers
        for _ in range(2):
            started = time.perf_counter()
            model.sweep(GRID, METRICS, stop_time=20, client=client, progress=False)
            wall = time.perf_counter() - started
            print(f"python on LocalCluster, 2 workers x 1 thread: {wall:.3f} s, {runs / wall:.0f} runs/s")


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "overhead"
    if what == "overhead":
        overhead(int(sys.argv[2]) if len(sys.argv) > 2 else 200)
    else:
        sweep()
