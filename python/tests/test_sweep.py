"""`Model.sweep` locally and on a Dask LocalCluster, against the closed
form of the seed's Example 1 and against each other (to the last bit);
structural parameters compiled again per value; Ctrl-C stopping a run and
a sweep; `Model.export_fmu` read by FMPy; `Linear.to_control`. Run by
`make test` (tests/cli/python.rs) in target/venv.
"""

import _thread
import math
import threading
from pathlib import Path

import numpy as np
import pytest

import vibc

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE1 = ROOT / "examples" / "spring_mass_damper.vib"

# A structural parameter (the array size n) and a run-time one (k):
# x_i' = -k i x_i, x_i(0) = 1, so total(T) = sum_{i=1..n} exp(-k i T).
DECAYS = """model Decays
  parameter Integer n = 1;
  parameter Real k = 1;
  Real x[n](each start = 1, each fixed = true);
  Real total = sum(x);
equation
  for i in 1:n loop
    der(x[i]) = -k*i*x[i];
  end for;
  annotation(experiment(StopTime = 0.5, Tolerance = 1e-9));
end Decays;
"""


def amplitude(f_hz, d, k=1000.0, m=10.0, f0=100.0):
    """Example 1's steady amplitude, derived here: x = X cos(w t - theta)
    in m x'' + d x' + k x = F0 cos(w t) gives X = F0/|k - m w^2 + i d w|."""
    w = 2 * math.pi * f_hz
    return f0 / math.hypot(k - m * w * w, d * w)


@pytest.fixture(scope="module")
def example1():
    return vibc.compile(EXAMPLE1)


GRID = {"source.f": np.linspace(0.5, 2.5, 40), "springDamper.d": np.linspace(60, 150, 50)}
METRICS = ["amplitude(mass.s, 5)", "max(abs(mass.v))"]


@pytest.fixture(scope="module")
def local_table(example1):
    return example1.sweep(GRID, METRICS, stop_time=20, progress=False)


def test_a_local_sweep_follows_the_closed_form(local_table):
    t = local_table
    assert list(t.columns) == ["source.f", "springDamper.d", *METRICS, "error"]
    assert len(t) == 2000 and t["error"].isna().all()
    # Grid order: the first name varies slowest.
    assert t["source.f"].iloc[0] == t["source.f"].iloc[49] == 0.5 and t["source.f"].iloc[50] > 0.5
    assert np.array_equal(t["springDamper.d"].iloc[:50].to_numpy(), GRID["springDamper.d"])
    closed = np.array([amplitude(f, d) for f, d in zip(t["source.f"], t["springDamper.d"])])
    assert np.max(np.abs(t["amplitude(mass.s, 5)"] - closed) / closed) < 1e-4


def test_one_thread_gives_the_rows_of_two(example1, local_table):
    grid = {"source.f": GRID["source.f"][:1], "springDamper.d": GRID["springDamper.d"]}
    one = example1.sweep(grid, METRICS, stop_time=20, threads=1, progress=False)
    assert one.equals(local_table.iloc[:50])


def test_a_sweep_on_a_dask_cluster_is_the_local_one_to_the_last_bit(example1, local_table):
    distributed = pytest.importorskip("distributed")  # in tests/requirements.txt: runs under make test
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
                                  processes=True) as cluster, distributed.Client(cluster) as client:
        compiles = client.run(lambda: vibc.compile_count())
        table = example1.sweep(GRID, METRICS, stop_time=20, client=client, progress=False)
        # The workers got the compiled model (JSON), not its source.
        assert client.run(lambda: vibc.compile_count()) == compiles
        # A structural parameter: compiled here per value, each shipped.
        decays = vibc.compile(DECAYS)
        remote = decays.sweep({"n": [1, 3], "k": [1.0, 2.0]}, ["final(total)"], client=client, progress=False)
    assert table.equals(local_table)
    for name in table.columns[:-1]:
        a, b = table[name].to_numpy(), local_table[name].to_numpy()
        assert a.tobytes() == b.tobytes(), name
    local = decays.sweep({"n": [1, 3], "k": [1.0, 2.0]}, ["final(total)"], progress=False)
    assert remote.equals(local)


def test_a_structural_parameter_is_compiled_again_per_value():
    decays = vibc.compile(DECAYS)
    before = vibc.compile_count()
    t = decays.sweep({"k": [1.0, 2.0], "n": [1, 2, 3]}, ["final(total)"], progress=False)
    assert vibc.compile_count() - before == 3  # once per n, whatever k
    assert list(t["n"]) == [1, 2, 3, 1, 2, 3] and list(t["k"]) == [1, 1, 1, 2, 2, 2]
    for k, n, total in zip(t["k"], t["n"], t["final(total)"]):
        closed = sum(math.exp(-k * i * 0.5) for i in range(1, int(n) + 1))
        assert abs(total - closed) < 1e-6, (k, n)
    # Only structural names: one run per value.
    only = decays.sweep({"n": [2, 4]}, ["final(total)"], progress=False)
    assert np.allclose(only["final(total)"], [sum(math.exp(-0.5 * i) for i in range(1, n + 1)) for n in (2, 4)],
                       atol=1e-6)
    # A value the compiler refuses is that row's error; the rest run.
    with pytest.warns(RuntimeWarning, match="1 of 2 runs failed"):
        bad = decays.sweep({"n": [2, -1]}, ["final(total)"], progress=False)
    assert bad["error"].iloc[0] is None and bad["error"].iloc[1].startswith("compiling with n=-1")
    assert math.isnan(bad["final(total)"].iloc[1])
    # An unpickled model does not know its source.
    import pickle

    with pytest.raises(ValueError, match="compile it with vibc.compile"):
        pickle.loads(pickle.dumps(decays)).sweep({"n": [1, 2]}, ["final(total)"], progress=False)


def test_a_bad_request_raises_before_any_run(example1):
    with pytest.raises(vibc.ParameterError, match="did you mean `springDamper.d`"):
        example1.sweep({"springDamper.dd": [1, 2]}, METRICS, progress=False)
    with pytest.raises(ValueError, match="max\\(mass.z\\)"):
        example1.sweep({"source.f": [1]}, ["max(mass.z)"], progress=False)
    with pytest.raises(ValueError, match="unexpected"):
        example1.sweep({"source.f": [1]}, ["max(mass.s; 2)"], progress=False)
    with pytest.raises(ValueError, match="no values"):
        example1.sweep({"source.f": []}, METRICS, progress=False)
    # A value out of a bound is that run's error (the sweep goes on).
    with pytest.warns(RuntimeWarning, match="1 of 2 runs failed"):
        t = example1.sweep({"springDamper.d": [100, -5]}, ["final(mass.s)"], progress=False)
    assert t["error"].iloc[0] is None and "E0308" in t["error"].iloc[1]


def interrupt_after(seconds):
    """Ctrl-C as the terminal or Jupyter sends it, to the main thread."""
    timer = threading.Timer(seconds, _thread.interrupt_main)
    timer.start()
    return timer


def test_ctrl_c_stops_a_simulation_and_a_sweep(example1):
    # Either would take minutes if not stopped; the native call counts the
    # runs it stopped (Python would raise KeyboardInterrupt anyway once
    # the call returned).
    before = vibc._vibc.interrupt_count()
    timer = interrupt_after(0.5)
    with pytest.raises(KeyboardInterrupt):
        example1.simulate(stop_time=1e5, interval=0.01, vars=["mass.s"])
    timer.join()
    assert vibc._vibc.interrupt_count() == before + 1
    timer = interrupt_after(0.5)
    with pytest.raises(KeyboardInterrupt):
        example1.sweep({"source.f": np.linspace(0.5, 2.5, 100_000)}, ["final(mass.s)"], threads=1, progress=False)
    timer.join()
    assert vibc._vibc.interrupt_count() == before + 2
    # The model is still usable.
    assert len(example1.simulate(stop_time=1)) == 101


def test_an_exported_fmu_runs_in_fmpy_as_the_model_does(example1, tmp_path):
    fmpy = pytest.importorskip("fmpy")  # in tests/requirements.txt: runs under make test
    path = tmp_path / "example1.fmu"
    example1.export_fmu(path, kind="cs")
    assert fmpy.read_model_description(str(path)).coSimulation is not None
    fmpy_result = fmpy.simulate_fmu(str(path), stop_time=2.0, output_interval=0.01, output=["mass.s"])
    ours = example1.simulate(stop_time=2.0, interval=0.01, vars=["mass.s"])
    assert np.allclose(fmpy_result["mass.s"], ours["mass.s"], rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="kind must be"):
        example1.export_fmu(tmp_path / "x.fmu", kind="xx")


def test_a_linear_model_as_a_python_control_state_space(example1):
    control = pytest.importorskip("control")  # in tests/requirements.txt: runs under make test
    lin = example1.linearize(["force.f"], ["mass.s"])
    sys = lin.to_control()
    assert sys.input_labels == ["force_f"] and sys.output_labels == ["mass_s"]
    assert sorted(sys.state_labels) == sorted(n.replace(".", "_") for n in lin.states)
    # 1/(m s^2 + c s + k): static gain 1/k, poles -c/2m ± i sqrt(k/m - (c/2m)^2).
    assert abs(control.dcgain(sys) - 1e-3) < 1e-12
    poles = sorted(control.poles(sys), key=lambda p: p.imag)
    assert np.allclose(poles, [complex(-5, -math.sqrt(75)), complex(-5, math.sqrt(75))], atol=1e-9)


DRIVEN = """model Driven "Example 1's mass, spring and damper, driven by an input force"
  input Real u "force";
  parameter Real m = 10, c = 100, k = 1000;
  Real x(start = 0, fixed = true);
  Real v(start = 0, fixed = true);
equation
  der(x) = v;
  m*der(v) = u - c*v - k*x;
end Driven;
"""


def step_response(t, m=10.0, c=100.0, k=1000.0):
    """x(t)/F of m x'' + c x' + k x = F (t >= 0), at rest at 0, derived
    here: (1 - e^(-z wn t)(cos wd t + z/sqrt(1-z^2) sin wd t))/k."""
    if t <= 0:
        return 0.0
    wn, z = math.sqrt(k / m), c / (2 * math.sqrt(k * m))
    wd = wn * math.sqrt(1 - z * z)
    return (1 - math.exp(-z * wn * t) * (math.cos(wd * t) + z / math.sqrt(1 - z * z) * math.sin(wd * t))) / k


def test_a_session_is_driven_from_python_step_by_step():
    model = vibc.compile(DRIVEN)
    s = model.session(stop_time=3, tol=1e-10)
    assert s.inputs == ["u"] and s.time == 0 and s["x"] == 0
    # 50 N from t = 0 to 1, then 0: x = 50 (h(t) - h(t - 1)), superposed.
    s.set_input("u", 50.0)
    worst = 0.0
    while s.time < 3 - 1e-9:
        if abs(s.time - 1.0) < 1e-9:
            s.set_input("u", 0.0)
        s.step(0.01)
        expected = 50 * (step_response(s.time) - step_response(s.time - 1.0))
        worst = max(worst, abs(s["x"] - expected))
    assert worst < 1e-7, worst
    assert abs(s.time - 3) < 1e-9 and s["u"] == 0.0 and set(s.values()) >= {"x", "v"}
    with pytest.raises(vibc.ParameterError, match="its inputs: u"):
        s.set_input("x", 1.0)
    with pytest.raises(ValueError, match="finite"):
        s.advance_to(float("nan"))
