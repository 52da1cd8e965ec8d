"""`Model.sweep`: a parameter grid simulated locally (the native sweep on
Rust threads, the GIL released) or on a Dask cluster (the compiled model
sent once to every worker, the grid in batches), as one pandas DataFrame
in grid order.

In: a `Model`, the grid (names to values), the metrics' texts, options.
Out: the DataFrame (a column per grid name, per metric as written, and
`error`). Must not: simulate or evaluate metrics itself (the native
`Model.sweep` does, exactly as `vibc sweep`), or reorder rows.
"""

from __future__ import annotations

import itertools
import math
import warnings
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

# What the native sweep returns for a range of the grid: the parameter
# values and metrics (a row per run), errors and warnings.
Part = Tuple[np.ndarray, np.ndarray, List[Optional[str]], List[List[str]]]


def sweep(model: Any, grid: Any, metrics: Sequence[str], *, client: Any, threads: Optional[int],
          batch_size: Optional[int], progress: bool, options: Dict[str, Any]) -> Any:
    import pandas as pd  # the table's type; pandas is needed for sweeps

    if not hasattr(grid, "items") or len(grid) == 0:
        raise ValueError("grid must map at least one parameter (or `x.start`) name to its values")
    names = [str(n) for n in grid]
    values = [[float(v) for v in np.atleast_1d(np.asarray(grid[n], dtype=float))] for n in grid]
    for n, v in zip(names, values):
        if not v:
            raise ValueError(f"grid[{n!r}] has no values")
    metrics = [str(m) for m in metrics]
    if not metrics:
        raise ValueError("a sweep needs at least one metric, e.g. `max(abs(mass.s))`")
    if batch_size is not None and batch_size < 1:
        raise ValueError("batch_size must be at least 1")
    if threads is not None and threads < 1:
        raise ValueError("threads must be at least 1 (None: one per core)")
    total = math.prod(len(v) for v in values)
    structural = {p.name for p in model.parameters if p.structural}
    bar = _bar(total) if progress else None
    try:
        if any(n in structural for n in names):
            params, results, errors, notes = _structural(model, names, values, metrics, structural, client,
                                                         threads, batch_size, bar, options)
        else:
            params, results, errors, notes = _run(model, names, values, metrics, client, threads, batch_size,
                                                  bar, options)
    finally:
        if bar is not None:
            bar.close()
    table = pd.DataFrame({n: params[:, k] for k, n in enumerate(names)})
    for k, m in enumerate(metrics):
        table[m] = results[:, k]
    table["error"] = pd.Series(errors, dtype=object)
    _report(table, names, errors, notes)
    return table


def _run(model: Any, names: List[str], values: List[List[float]], metrics: List[str], client: Any,
         threads: Optional[int], batch_size: Optional[int], bar: Any, options: Dict[str, Any]
         ) -> Tuple[np.ndarray, np.ndarray, List[Optional[str]], List[List[str]]]:
    """The whole grid of run-time settings on one compiled model."""
    grid = list(zip(names, values))
    if client is None:
        seen = [0]

        def tick(done: int) -> None:
            if bar is not None and done > seen[0]:
                bar.update(done - seen[0])
                seen[0] = done

        p, m, e, w = model._native.sweep(grid, metrics, 0, None, threads, progress=tick, **options)
        tick(len(e))
        return p, m, e, w
    return _on_dask(client, model, grid, metrics, batch_size, bar, options)


def _on_dask(client: Any, model: Any, grid: List[Tuple[str, List[float]]], metrics: List[str],
             batch_size: Optional[int], bar: Any, options: Dict[str, Any]
             ) -> Tuple[np.ndarray, np.ndarray, List[Optional[str]], List[List[str]]]:
    from distributed import as_completed

    # The request is checked here (names, metrics, values) before anything
    # is shipped: an empty range runs nothing.
    model._native.sweep(grid, metrics, 0, 0, 1, **options)
    total = math.prod(len(v) for _, v in grid)
    if batch_size is None:
        workers = sum(client.nthreads().values()) or 1
        batch_size = max(1, math.ceil(total / (4 * workers)))
    # Pickled once (the compiled JSON), held by every worker.
    shipped = client.scatter(model, broadcast=True, hash=False)
    spans = [(a, min(a + batch_size, total)) for a in range(0, total, batch_size)]
    futures = [client.submit(run_batch, shipped, grid, metrics, a, b, options, pure=False) for a, b in spans]
    sizes = {f.key: b - a for f, (a, b) in zip(futures, spans)}
    try:
        for future in as_completed(futures):
            if bar is not None:
                bar.update(sizes[future.key])
        # In the futures' order: the spans', which is grid order.
        parts: List[Part] = client.gather(futures)
    except BaseException:
        client.cancel(futures)
        raise
    p = np.concatenate([part[0] for part in parts])
    m = np.concatenate([part[1] for part in parts])
    e = [x for part in parts for x in part[2]]
    w = [x for part in parts for x in part[3]]
    if len(e) != total:
        raise RuntimeError(f"the cluster returned {len(e)} of {total} runs")
    return p, m, e, w


def run_batch(model: Any, grid: List[Tuple[str, List[float]]], metrics: List[str], first: int, last: int,
              options: Dict[str, Any]) -> Part:
    """One batch on a Dask worker: grid points `first..last`, one thread."""
    return model._native.sweep(grid, metrics, first, last, 1, **options)


def _structural(model: Any, names: List[str], values: List[List[float]], metrics: List[str], structural: set,
                client: Any, threads: Optional[int], batch_size: Optional[int], bar: Any, options: Dict[str, Any]
                ) -> Tuple[np.ndarray, np.ndarray, List[Optional[str]], List[List[str]]]:
    """A grid with structural parameters: for each combination of their
    values, the model compiled again here (and shipped, on Dask), and its
    run-time sub-grid swept; the rows put back in grid order."""
    from . import CompileError, compile

    if model._source is None:
        raise ValueError(
            "a structural parameter is swept by compiling the model again for each value, and this model was "
            "not compiled from its source in this process (it was unpickled): compile it with vibc.compile")
    source, class_name, settings, libs = model._source
    sizes = [len(v) for v in values]
    strides = [math.prod(sizes[k + 1:]) for k in range(len(sizes))]
    total = math.prod(sizes)
    fixed = [k for k, n in enumerate(names) if n in structural]
    free = [k for k in range(len(names)) if k not in fixed]
    params = np.array(list(itertools.product(*values)), dtype=float).reshape(total, len(names))
    results = np.full((total, len(metrics)), np.nan)
    errors: List[Optional[str]] = [None] * total
    notes: List[List[str]] = [[] for _ in range(total)]
    for digits in itertools.product(*[range(sizes[k]) for k in fixed]):
        base = sum(d * strides[k] for d, k in zip(digits, fixed))
        where = [base + sum(d * strides[k] for d, k in zip(sub, free))
                 for sub in itertools.product(*[range(sizes[k]) for k in free])]
        chosen = {names[k]: _override(values[k][d]) for d, k in zip(digits, fixed)}
        try:
            compiled = compile(source, model=class_name, set={**settings, **chosen}, lib=libs)
            # No run-time names left: a grid of one point, the model as compiled.
            _, m, e, w = _run(compiled, [names[k] for k in free], [values[k] for k in free], metrics, client,
                              threads, batch_size, bar, options)
        except CompileError as error:
            said = ", ".join(f"{n}={v}" for n, v in chosen.items())
            first = str(error).strip().splitlines()[0] if str(error).strip() else "it did not compile"
            m = np.full((len(where), len(metrics)), np.nan)
            e, w = [f"compiling with {said}: {first}"] * len(where), [[] for _ in where]
            if bar is not None:
                bar.update(len(where))
        for row, i in enumerate(where):
            results[i] = m[row]
            errors[i], notes[i] = e[row], w[row]
    return params, results, errors, notes


def _override(x: float) -> str:
    """A structural value as `set=` takes it: whole numbers without a
    decimal point (an Integer parameter takes no `3.0`)."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


def _report(table: Any, names: List[str], errors: List[Optional[str]], notes: List[List[str]]) -> None:
    """Failed runs and runs with warnings, said as Python warnings (the
    command line says them on standard error)."""
    def at(i: int) -> str:
        return ", ".join(f"{n} = {table[n].iloc[i]:g}" for n in names)

    failed = [i for i, e in enumerate(errors) if e is not None]
    if failed:
        warnings.warn(f"{len(failed)} of {len(errors)} runs failed (their metrics are NaN, the error is in the "
                      f"`error` column); the first, at {at(failed[0])}: {errors[failed[0]]}", RuntimeWarning,
                      stacklevel=3)
    warned = [i for i, w in enumerate(notes) if w]
    if warned:
        warnings.warn(f"{len(warned)} of {len(errors)} runs gave warnings (their metrics may be inaccurate); the "
                      f"first, at {at(warned[0])}: {'; '.join(notes[warned[0]])}", RuntimeWarning, stacklevel=3)


def _bar(total: int) -> Any:
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc="sweep", unit="run")
