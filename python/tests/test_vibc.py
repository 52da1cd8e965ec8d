"""The `vibc` Python package against closed forms derived here: the seed's
Example 1 with its own values, with parameters and start values set from
Python (without compiling again), the errors a bad model, a bad name and a
failing run raise, pickling, threads, and the GIL released while a run
goes on. Run by `make test` (tests/cli/python.rs) in target/venv.
"""

import math
import os
import pickle
import re
import threading
from pathlib import Path

import numpy as np
import pytest

import vibc

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE1 = ROOT / "examples" / "spring_mass_damper.vib"
PENDULUM = ROOT / "examples" / "spring_pendulum.vib"


def driven_oscillator(m, c, k, f0, w, x0, v0):
    """x(t) of m x'' + c x' + k x = F0 cos(w t), x(0) = x0, x'(0) = v0,
    underdamped: X cos(w t - θ) plus the decaying free motion that meets
    the initial conditions."""
    wn = math.sqrt(k / m)
    zeta = c / (2 * math.sqrt(k * m))
    wd = wn * math.sqrt(1 - zeta * zeta)
    X = f0 / math.hypot(k - m * w * w, c * w)
    theta = math.atan2(c * w, k - m * w * w)
    a = x0 - X * math.cos(theta)
    b = (v0 - X * w * math.sin(theta) + zeta * wn * a) / wd
    return lambda t: X * np.cos(w * t - theta) + np.exp(-zeta * wn * t) * (a * np.cos(wd * t) + b * np.sin(wd * t))


def example1(k=1000.0, x0=0.01, v0=0.01):
    """The seed's Example 1: m = 10 kg, c = 100 N·s/m, F0 = 100 N, ω = 8.16 rad/s."""
    return driven_oscillator(10.0, 100.0, k, 100.0, 8.16, x0, v0)


@pytest.fixture(scope="module")
def model():
    return vibc.compile(EXAMPLE1)


def test_example1_follows_its_closed_form(model):
    r = model.simulate()
    assert len(r) == 1001 and r.time[-1] == 10.0
    x = r["mass.s"]
    assert np.max(np.abs(x - example1()(r.time))) < 1e-5
    # Columns are views of one array, not copies.
    assert x.base is not None and np.shares_memory(x, r.values)
    assert r.unit("mass.s") == "m"


def test_parameters_and_starts_do_not_compile_again(model):
    before = vibc.compile_count()
    for params, starts, exact in [
        ({"springDamper.c": 2000}, {}, example1(k=2000.0)),
        ({}, {"mass.s": -0.02, "mass.v": 0.5}, example1(x0=-0.02, v0=0.5)),
        ({"springDamper.c": 1500}, {"mass.s": 0.03}, example1(k=1500.0, x0=0.03)),
    ]:
        r = model.simulate(params=params, starts=starts, vars=["mass.s"], stop_time=5, interval=0.05)
        assert r.names == ["mass.s"] and len(r) == 101
        assert np.max(np.abs(r["mass.s"] - exact(r.time))) < 1e-5, (params, starts)
    assert vibc.compile_count() == before


def test_the_description_lists_parameters_variables_and_states(model):
    c = next(p for p in model.parameters if p.name == "springDamper.c")
    assert (c.value, c.unit, c.structural) == (1000.0, "N/m", False)
    assert model.states == ["mass.s", "mass.v"]
    s = next(v for v in model.variables if v.name == "mass.s")
    assert s.state and s.unit == "m" and s.description


def test_a_compile_error_carries_every_diagnostic_and_renders_as_the_cli():
    src = "model Bad\n  Real x(start = 1);\nequation\n  der(x) = -y;\n  der(z) = 1;\nend Bad;\n"
    with pytest.raises(vibc.CompileError) as e:
        vibc.compile(src)
    codes = [(d.code, d.line, d.column) for d in e.value.diagnostics]
    assert codes == [("E0202", 4, 13), ("E0202", 5, 7)], codes
    text = str(e.value)
    assert "error[E0202]" in text and "<string>:4:13" in text and "der(x) = -y;" in text
    with pytest.raises(vibc.CompileError, match="E0001"):
        vibc.compile("no/such/model.vib")


def test_names_that_cannot_be_set_raise_with_a_hint(model):
    with pytest.raises(vibc.ParameterError, match="did you mean `springDamper.c`"):
        model.simulate(params={"springDamper.cc": 1})
    with pytest.raises(vibc.ParameterError, match="violates min"):
        model.simulate(params={"springDamper.c": -1})
    with pytest.raises(KeyError, match="mass.q"):
        model.simulate(vars=["mass.q"])
    chain = vibc.compile(ROOT / "examples" / "mass_chain.vib", set={"N": 3})
    with pytest.raises(vibc.ParameterError, match=r"structural.*set="):
        chain.simulate(params={"N": 4})
    masses = [v.name for v in chain.variables if re.fullmatch(r"m\[\d+\]\.s", v.name)]
    assert masses == ["m[1].s", "m[2].s", "m[3].s"]


def test_a_failed_run_raises_with_what_it_computed():
    src = """model Decay
  Real x(start = 1, fixed = true);
equation
  der(x) = -x;
  assert(time < 0.5, "stop at half a second");
  annotation(experiment(StopTime = 1, Interval = 0.01));
end Decay;
"""
    m = vibc.compile(src)
    with pytest.raises(vibc.SimulationError) as e:
        m.simulate()
    err = e.value
    assert err.code == "E0507" and "stop at half a second" in str(err)
    assert 0.45 <= err.time <= 0.51
    partial = err.result
    assert 0.4 < partial.time[-1] <= 0.5
    assert np.max(np.abs(partial["x"] - np.exp(-partial.time))) < 1e-5


def test_a_model_pickles_and_simulates_the_same(model):
    again = pickle.loads(pickle.dumps(model))
    a, b = model.simulate(vars=["mass.s"]), again.simulate(vars=["mass.s"])
    assert np.array_equal(a["mass.s"], b["mass.s"]) and np.array_equal(a.time, b.time)
    with pytest.raises(ValueError, match="compile the model again"):
        vibc._from_json("{}")
    with pytest.raises(ValueError, match="not a compiled vibc model"):
        vibc._from_json("[1, 2")


def test_threads_simulate_at_once_and_match_serial_runs(model):
    ks = [800.0, 1000.0, 1200.0, 1400.0, 1600.0, 1800.0]
    serial = [model.simulate(params={"springDamper.c": k}, vars=["mass.s"])["mass.s"] for k in ks]
    out = [None] * len(ks)

    def run(i):
        out[i] = model.simulate(params={"springDamper.c": ks[i]}, vars=["mass.s"])["mass.s"]

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(ks))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k, a, b in zip(ks, serial, out):
        assert np.array_equal(a, b), k


def test_the_gil_is_released_while_a_run_goes_on():
    pendulum = vibc.compile(PENDULUM)
    done = threading.Event()

    def long_run():
        pendulum.simulate(stop_time=100, vars=["revolute.phi"])
        done.set()

    t = threading.Thread(target=long_run)
    t.start()
    spins = 0
    while not done.is_set():
        spins += 1
    t.join()
    # Holding the GIL for the whole run, the simulation would leave this
    # loop a few switch intervals at most; released, it spins freely.
    assert spins > 100_000, spins


def test_results_as_a_dataframe_a_plot_and_html(model):
    pd = pytest.importorskip("pandas")  # in tests/requirements.txt: runs under make test
    r = model.simulate(vars=["mass.s", "mass.v"], stop_time=1, interval=0.1)
    df = r.to_pandas()
    assert isinstance(df, pd.DataFrame) and list(df.columns) == ["mass.s", "mass.v"] and df.index.name == "time"
    assert np.array_equal(df["mass.s"].to_numpy(), r["mass.s"])
    import matplotlib

    matplotlib.use("Agg")
    ax = r.plot(["mass.s"])
    (line,) = ax.get_lines()
    assert np.array_equal(line.get_ydata(), r["mass.s"]) and line.get_label() == "mass.s (m)"
    html = r._repr_html_()
    assert "<th>mass.s</th>" in html and "11 points" in html


def test_a_two_mass_chain_linearizes_to_the_matrices_of_m_c_and_k():
    chain = vibc.compile(ROOT / "examples" / "mass_chain.vib", set={"N": 2})
    lin = chain.linearize(["pull.f"], ["m[2].s"])
    k, d, m = 1000.0, 5.0, 1.0
    K = np.array([[2 * k, -k], [-k, k]])
    C = np.array([[2 * d, -d], [-d, d]])
    # x = (s1, s2, v1, v2): x' = [[0, I], [-K/m, -C/m]] x + [0, 0, 0, 1/m] u.
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-K / m, -C / m]])
    order = ["m[1].s", "m[2].s", "m[1].v", "m[2].v"]
    p = [lin.states.index(n) for n in order]
    assert np.allclose(lin.A[np.ix_(p, p)], A, rtol=0, atol=1e-9)
    assert np.allclose(lin.B[p, 0], [0, 0, 0, 1 / m], atol=1e-12)
    assert np.allclose(lin.C[0, p], [0, 1, 0, 0], atol=1e-12) and lin.D.shape == (1, 1) and lin.D[0, 0] == 0
    assert (lin.inputs, lin.outputs) == (["pull.f"], ["m[2].s"])


def test_the_spring_pendulums_modes_follow_its_linearization_by_hand():
    # About the hanging equilibrium: I = m l^2, stiffness m g l from
    # gravity plus k (l/2)^2 from the spring at mid-rod, damping c (l/2)^2.
    m, l, k, c, g = 2.0, 0.5, 20.0, 20.0, 9.81
    inertia, stiffness, damping = m * l * l, m * g * l + k * (l / 2) ** 2, c * (l / 2) ** 2
    wn = math.sqrt(stiffness / inertia)
    zeta = damping / (2 * math.sqrt(stiffness * inertia))
    assert abs(wn - 4.7032) < 1e-4 and abs(zeta - 0.2658) < 1e-4
    pendulum = vibc.compile(PENDULUM)
    (mode,) = pendulum.modes(at="steady", input_values={"moment.tau": 0})
    assert abs(mode.omega_n - wn) < 1e-6 * wn and abs(mode.zeta - zeta) < 1e-6
    assert mode.shape == {"revolute.phi": 1.0} and mode.kind == "oscillatory"


def test_the_frequency_response_is_the_command_lines(model):
    import json
    import subprocess

    # The command line the harness built (tests/cli/python.rs sets it).
    vibc_bin = os.environ.get("VIBC_BIN", str(ROOT / "target" / "debug" / "vibc"))
    out = subprocess.run(
        [vibc_bin, "freqresp", str(EXAMPLE1), "--input", "force.f", "--output", "mass.s", "--points", "50", "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    cli = json.loads(out)
    g = model.freqresp("force.f", "mass.s", cli["omega"])
    assert np.allclose(np.abs(g), cli["magnitude"], rtol=1e-12, atol=0)
    # And both are 1/|k - m w^2 + j c w|.
    w = np.array(cli["omega"])
    assert np.allclose(np.abs(g), 1 / np.abs(1000 - 10 * w**2 + 1j * 100 * w), rtol=1e-9)
