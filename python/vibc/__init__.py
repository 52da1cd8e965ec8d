"""vibc from Python: compile an acausal vibration model once, simulate it
with other parameter and start values without compiling again.

    >>> import vibc
    >>> m = vibc.compile("examples/spring_mass_damper.vib")
    >>> r = m.simulate(params={"springDamper.c": 2000})
    >>> r["mass.s"][:3]                                      # a NumPy array

Names follow the command line's (`vibc run --set`, `--vars`, `--stop-time`).
The GIL is released while a model compiles and while it simulates, so
threads run simulations at once. Models pickle (as their compiled JSON).

In: paths, class names or source text; values by name. Out: `Model`,
`Result` (NumPy arrays), and the exceptions `CompileError`,
`ParameterError` and `SimulationError`. Must not: compute anything itself
(the native module `vibc._vibc` does, on vibc's compiler and runtime).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _vibc
from ._vibc import ParameterError

__all__ = [
    "compile", "Model", "Session", "Result", "Parameter", "Variable", "Diagnostic", "Linear", "Mode",
    "CompileError", "ParameterError", "SimulationError", "compile_count",
]


@dataclass(frozen=True)
class Diagnostic:
    """One error of a compilation: its stable code, message, hint and where."""

    code: str
    message: str
    hint: Optional[str]
    file: Optional[str]
    line: Optional[int]
    column: Optional[int]


class CompileError(Exception):
    """A model that did not compile: `diagnostics`, every error as data;
    `str()` is the command line's rendering (file:line:column, the source
    line, the code and the hint)."""

    def __init__(self, text: str, diagnostics: Sequence[Diagnostic]):
        super().__init__(text)
        self.text = text
        self.diagnostics = list(diagnostics)

    def __str__(self) -> str:
        return self.text


class SimulationError(RuntimeError):
    """A run that failed: `code` (E05xx), `message`, `time` where it
    stopped, and `result`, what it computed up to there (None for a
    session, which stays at that time)."""

    def __init__(self, code: str, message: str, time: float, text: str, result: Optional["Result"]):
        super().__init__(text)
        self.code, self.message, self.time, self.result = code, message, time, result


@dataclass(frozen=True)
class Parameter:
    """A parameter: its value, unit, bounds and description; a structural
    one shaped the model (changing it means `compile(..., set=...)`)."""

    name: str
    type: str
    value: Optional[float]
    unit: Optional[str]
    min: Optional[float]
    max: Optional[float]
    description: Optional[str]
    structural: bool


@dataclass(frozen=True)
class Variable:
    """A variable the results can hold: unit, description, and whether the
    integrator solves for it (a state)."""

    name: str
    type: str
    unit: Optional[str]
    description: Optional[str]
    state: bool


class Result:
    """Results at the output times: `time`, and `result[name]`, each a
    NumPy array (a view of one 2-D array, `values`, a row per time)."""

    def __init__(self, time: np.ndarray, names: Sequence[str], values: np.ndarray, units: Mapping[str, Optional[str]]):
        self.time = time
        self.names: List[str] = list(names)
        self.values = values
        self._index = {n: k for k, n in enumerate(self.names)}
        self._units = dict(units)

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.values[:, self._index[name]]
        except KeyError:
            raise KeyError(f"the results have no variable `{name}` (they have {len(self.names)}: see .names)") from None

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.time)

    def unit(self, name: str) -> Optional[str]:
        """The unit of variable `name`, if it has one."""
        return self._units.get(name)

    def to_pandas(self) -> Any:
        """A pandas DataFrame indexed by time (pandas must be installed)."""
        import pandas as pd  # optional dependency

        return pd.DataFrame(self.values, index=pd.Index(self.time, name="time"), columns=self.names)

    def plot(self, names: Optional[Sequence[str]] = None, ax: Any = None) -> Any:
        """Plots `names` (default: all) against time with matplotlib; returns the axes."""
        import matplotlib.pyplot as plt  # optional dependency

        if ax is None:
            _, ax = plt.subplots()
        for n in names or self.names:
            unit = self.unit(n)
            ax.plot(self.time, self[n], label=f"{n} ({unit})" if unit else n)
        ax.set_xlabel("time (s)")
        ax.legend()
        return ax

    def __repr__(self) -> str:
        span = f"t = {self.time[0]:g} to {self.time[-1]:g}" if len(self.time) else "no points"
        return f"<vibc.Result: {len(self.names)} variables, {len(self.time)} points, {span}>"

    def _repr_html_(self) -> str:
        head = "".join(f"<th>{n}</th>" for n in ["time"] + self.names[:8])
        rows = []
        shown = list(range(min(5, len(self.time))))
        for i in shown:
            cells = "".join(f"<td>{v:.6g}</td>" for v in [self.time[i]] + [self.values[i, k] for k in range(min(8, len(self.names)))])
            rows.append(f"<tr>{cells}</tr>")
        more = f"<p>{len(self.time)} points, {len(self.names)} variables</p>"
        return f"<table><tr>{head}</tr>{''.join(rows)}</table>{more}"


@dataclass(frozen=True)
class Linear:
    """A linear model about an operating point (deviations from it)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    states: List[str]
    inputs: List[str]
    outputs: List[str]
    time: float

    def to_control(self) -> Any:
        """The model as a python-control `StateSpace`, with the states',
        inputs' and outputs' names (python-control must be installed).
        python-control keeps `.` for subsystems' signals, so the names are
        written with `_` for `.` (`mass.s` is `mass_s`)."""
        import control  # optional dependency

        def labels(names: List[str]) -> List[str]:
            out = [n.replace(".", "_") for n in names]
            if len(set(out)) != len(out):
                raise ValueError(f"two names are the same with `_` for `.`: {names}")
            return out

        return control.ss(self.A, self.B, self.C, self.D, states=labels(self.states), inputs=labels(self.inputs),
                          outputs=labels(self.outputs))


@dataclass(frozen=True)
class Mode:
    """A mode: undamped natural frequency `omega_n` (rad/s; `freq_hz`),
    damped `omega_d`, damping ratio `zeta` (None when not oscillatory), its
    eigenvalue and its shape over the position states (largest entry 1)."""

    omega_n: float
    freq_hz: float
    omega_d: float
    zeta: Optional[float]
    kind: str
    eigenvalue: complex
    shape: Dict[str, float]


def _floats(d: Optional[Mapping[str, float]]) -> Dict[str, float]:
    return {k: float(v) for k, v in (d or {}).items()}


class Model:
    """A compiled model (from `vibc.compile`). Simulate it as often as you
    like: parameter and start values given to `simulate` do not compile it
    again. Usable from several threads at once; picklable."""

    def __init__(self, native: "_vibc.Model", source: Optional[Tuple[str, Optional[str], Dict[str, str], List[str]]] = None):
        self._native = native
        self._units = {v["name"]: v["unit"] for v in native.variables}
        # What it was compiled from (source, model, set, lib), to compile
        # it again for a structural parameter's values; None when unpickled.
        self._source = source

    @property
    def name(self) -> str:
        """The model's class name."""
        return self._native.name

    @property
    def parameters(self) -> List[Parameter]:
        """Every parameter that is not protected."""
        return [Parameter(**p) for p in self._native.parameters]

    @property
    def variables(self) -> List[Variable]:
        """Every variable that is not a parameter and not protected."""
        return [Variable(**v) for v in self._native.variables]

    @property
    def states(self) -> List[str]:
        """The states the integrator solves for."""
        return self._native.states

    @property
    def experiment(self) -> Tuple[float, float, float, float]:
        """The model's experiment: (start, stop, interval, tolerance)."""
        return self._native.experiment

    def simulate(
        self,
        stop_time: Optional[float] = None,
        interval: Optional[float] = None,
        tol: Optional[float] = None,
        atol: Optional[float] = None,
        params: Optional[Mapping[str, float]] = None,
        starts: Optional[Mapping[str, float]] = None,
        vars: Optional[Sequence[str]] = None,
    ) -> Result:
        """Simulates with the model's experiment, changed by the arguments:
        `params` sets non-structural parameters (a structural one raises
        `ParameterError` with the hint to compile with `set=`), `starts`
        sets start values by variable name (`{"mass.s": 0.1}`), `vars`
        chooses the variables to keep (default: all). A run that fails
        raises `SimulationError`, holding the partial `Result`."""
        time, names, values, error = self._native.simulate(
            stop_time, interval, tol, atol,
            {k: float(v) for k, v in (params or {}).items()},
            {k: float(v) for k, v in (starts or {}).items()},
            list(vars) if vars is not None else None,
        )
        result = Result(time, names, values, self._units)
        if error is not None:
            code, message, t, text = error
            raise SimulationError(code, message, t, text, result)
        return result

    def linearize(
        self,
        inputs: Sequence[str],
        outputs: Sequence[str],
        at: Union[str, float] = "start",
        input_values: Optional[Mapping[str, float]] = None,
        params: Optional[Mapping[str, float]] = None,
        starts: Optional[Mapping[str, float]] = None,
    ) -> "Linear":
        """The state-space model `x' = A x + B u, y = C x + D u` about `at`
        (`"start"`, `"steady"` or a time), as `vibc linearize`: the inputs
        are cut from their drivers; `input_values` holds cut inputs at
        values of your choice."""
        d = self._native.linearize(list(inputs), list(outputs), at, _floats(input_values), _floats(params), _floats(starts))
        return Linear(d["A"], d["B"], d["C"], d["D"], d["states"], d["inputs"], d["outputs"], d["time"])

    def modes(
        self,
        at: Union[str, float] = "start",
        count: Optional[int] = None,
        near: Optional[float] = None,
        input_values: Optional[Mapping[str, float]] = None,
        params: Optional[Mapping[str, float]] = None,
        starts: Optional[Mapping[str, float]] = None,
    ) -> List["Mode"]:
        """Natural frequencies, damping ratios and mode shapes, as `vibc
        modes`: every mode up to 64 states, else the 20 lowest (or the 10
        nearest `near` rad/s)."""
        found = self._native.modes(at, count, near, _floats(input_values), _floats(params), _floats(starts))
        return [Mode(m["omega_n"], m["freq_hz"], m["omega_d"], m["zeta"], m["kind"], complex(*m["eigenvalue"]), m["shape"]) for m in found]

    def freqresp(
        self,
        input: str,
        output: str,
        omega: Sequence[float],
        at: Union[str, float] = "start",
        input_values: Optional[Mapping[str, float]] = None,
        params: Optional[Mapping[str, float]] = None,
        starts: Optional[Mapping[str, float]] = None,
    ) -> np.ndarray:
        """G(jω) from `input` to `output` at the frequencies `omega`
        (rad/s), as `vibc freqresp`: a complex NumPy array."""
        re, im = self._native.freqresp(input, output, [float(w) for w in omega], at,
                                       _floats(input_values), _floats(params), _floats(starts))
        return re + 1j * im

    def session(
        self,
        stop_time: Optional[float] = None,
        tol: Optional[float] = None,
        atol: Optional[float] = None,
        params: Optional[Mapping[str, float]] = None,
        starts: Optional[Mapping[str, float]] = None,
    ) -> "Session":
        """A simulation you advance yourself (co-simulation from Python):
        it starts from consistent initial values at the start time; set
        the model's top-level inputs and advance it step by step, reading
        values as you go. `params` and `starts` as for `simulate`. A start
        that fails raises `SimulationError`."""
        try:
            native = self._native.session(stop_time, tol, atol, _floats(params), _floats(starts))
        except _vibc.RunError as e:
            raise SimulationError(*e.args, None) from None
        return Session(native)

    def sweep(
        self,
        grid: Mapping[str, Sequence[float]],
        metrics: Sequence[str],
        *,
        client: Any = None,
        threads: Optional[int] = None,
        batch_size: Optional[int] = None,
        progress: bool = True,
        stop_time: Optional[float] = None,
        interval: Optional[float] = None,
        tol: Optional[float] = None,
        atol: Optional[float] = None,
        params: Optional[Mapping[str, float]] = None,
        starts: Optional[Mapping[str, float]] = None,
    ) -> Any:
        """Simulates at every point of `grid` and reduces each run to
        `metrics`, as `vibc sweep`: a pandas DataFrame with a column per
        grid name and per metric (named as written) and `error` (None, or
        why that run failed: its metrics are NaN), a row per point in grid
        order (the Cartesian product, the first name varying slowest).

        `grid` maps parameter names, or `x.start` for a start value, to
        their values. A structural parameter is compiled again for each of
        its values (on this machine), which needs a model compiled from its
        source in this process. `metrics` are the command line's metric
        expressions: `max(abs(mass.s))`, `amplitude(mass.s, 3)`,
        `final(mass.v)`, …

        Without `client`, the runs go on `threads` threads of this process
        (default one per core) with the GIL released. With a
        `dask.distributed.Client`, the compiled model is sent once to every
        worker, the grid is cut into batches of `batch_size` points
        (default: about four per worker thread) that run there on one
        thread each, and the rows come back in grid order; on one machine
        the table is the local one to the last bit. `progress` shows a
        tqdm bar when tqdm is installed. Ctrl-C stops the sweep
        (`KeyboardInterrupt`; Dask's tasks are cancelled)."""
        from ._sweep import sweep

        return sweep(self, grid, metrics, client=client, threads=threads, batch_size=batch_size,
                      progress=progress, options=dict(stop_time=stop_time, interval=interval, tol=tol, atol=atol,
                                                      params=_floats(params), starts=_floats(starts)))

    def export_fmu(self, path: Union[str, "os.PathLike[str]"], kind: str = "both") -> None:
        """Writes the model as an FMI 2.0 FMU, as `vibc export-fmu`: `kind`
        is "me" (Model Exchange), "cs" (Co-Simulation) or "both". The FMU
        holds vibc's FMU library, found next to this package's native
        module, in `$VIBC_FMU_LIBRARY`, or next to a `vibc` on PATH."""
        self._native.export_fmu(os.fspath(path), kind, _fmu_library())

    def to_json(self) -> str:
        """The compiled model as JSON (`Compiled::to_json`; what pickling stores)."""
        return self._native.to_json()

    def __reduce__(self) -> Tuple[Any, Tuple[str]]:
        return (_from_json, (self.to_json(),))

    def __repr__(self) -> str:
        return f"<vibc.Model {self.name}: {len(self.states)} states>"


class Session:
    """A simulation in progress (from `Model.session`): `time`, `names`,
    `inputs`; `session["mass.s"]` is a variable's value now; `set_input`
    holds an input at a value from now on (the integration restarts
    there, as at an event); `advance_to(t)` or `step(dt)` integrate, with
    the GIL released, handling events on the way. A failure raises
    `SimulationError` and leaves the session at the last time reached."""

    def __init__(self, native: "_vibc.Session"):
        self._native = native
        self._index = {n: k for k, n in enumerate(native.names)}

    @property
    def time(self) -> float:
        """The current time."""
        return self._native.time

    @property
    def stop_time(self) -> float:
        """The stop time, never passed."""
        return self._native.stop_time

    @property
    def names(self) -> List[str]:
        """The variables a session reads."""
        return self._native.names

    @property
    def inputs(self) -> List[str]:
        """The model's top-level inputs."""
        return self._native.inputs

    def __getitem__(self, name: str) -> float:
        if name in self._index:
            return float(self._native.values()[self._index[name]])
        if name in self._native.inputs:
            return self._native.input(name)
        raise KeyError(f"the session has no variable `{name}` (see .names)")

    def values(self) -> Dict[str, float]:
        """Every variable's value now."""
        return dict(zip(self._native.names, self._native.values().tolist()))

    def set_input(self, name: str, value: float) -> None:
        """Holds top-level input `name` at `value` from now on."""
        try:
            self._native.set_input(name, float(value))
        except _vibc.RunError as e:
            raise SimulationError(*e.args, None) from None

    def advance_to(self, t: float) -> None:
        """Integrates to time `t` (at most the stop time)."""
        try:
            self._native.advance_to(float(t))
        except _vibc.RunError as e:
            raise SimulationError(*e.args, None) from None

    def step(self, dt: float) -> None:
        """Integrates `dt` further."""
        self.advance_to(self.time + dt)

    def __repr__(self) -> str:
        return f"<vibc.Session at t = {self.time:g} of {self.stop_time:g}: {len(self.inputs)} inputs>"


def _from_json(text: str) -> Model:
    return Model(_vibc.from_json(text))


def compile(
    source: Union[str, "os.PathLike[str]"],
    *,
    model: Optional[str] = None,
    set: Optional[Mapping[str, Union[float, bool, str]]] = None,
    lib: Optional[Sequence[Union[str, "os.PathLike[str]"]]] = None,
) -> Model:
    """Compiles a model: a `.vib`/`.mo` file, the full name of a class of a
    library (on MODELICAPATH or `lib`), or model source text. `model`
    chooses the class in a file; `set` gives values compiled in (structural
    parameters, `x.start` attributes); `lib` adds libraries. Raises
    `CompileError`, whose `diagnostics` list every error (file, line,
    column, code, message, hint) and whose `str()` is the command line's
    rendering."""
    settings = {k: _literal(v) for k, v in (set or {}).items()}
    libs = [os.fspath(p) for p in (lib or [])]
    try:
        native = _vibc.compile(os.fspath(source), model, [f"{k}={v}" for k, v in settings.items()], libs)
    except _vibc.CompileError as e:
        text, diagnostics = e.args
        raise CompileError(text, [Diagnostic(**d) for d in diagnostics]) from None
    return Model(native, (os.fspath(source), model, settings, libs))


def compile_count() -> int:
    """How many models this process compiled (tests check that setting
    values does not compile again)."""
    return _vibc.compile_count()


def _fmu_library() -> str:
    """vibc's FMU library (libvib_fmu.so), which every FMU holds."""
    import shutil

    here = os.path.dirname(os.path.realpath(_vibc.__file__))
    candidates = [os.environ.get("VIBC_FMU_LIBRARY", ""), os.path.join(here, "libvib_fmu.so"),
                  os.path.join(os.path.dirname(os.path.abspath(_vibc.__file__)), "libvib_fmu.so")]
    exe = shutil.which("vibc")
    if exe:
        candidates.append(os.path.join(os.path.dirname(os.path.realpath(exe)), "libvib_fmu.so"))
    for c in candidates:
        if c and os.path.isfile(c):
            return c
    raise FileNotFoundError(
        "vibc's FMU library libvib_fmu.so was not found (not in $VIBC_FMU_LIBRARY, next to the vibc package, "
        "or next to a vibc on PATH): `make run` (cargo build --release) builds it in target/release/; "
        "point VIBC_FMU_LIBRARY at it")


def _literal(v: Union[float, bool, str]) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)

