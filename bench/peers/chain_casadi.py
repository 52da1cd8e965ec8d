"""The mass chain of examples/mass_chain.vib with casadi's IDAS, whole
process: build the model, integrate to t = 1, write `m[1].s` and `m[N].s` at
the 101 output points — what `vibc run examples/mass_chain.vib --set N=… --stop-time 1
--vars "m[1].s,m[N].s"` does, at the same tolerances (rtol 1e-6, atol 1e-8).

    python chain_casadi.py N OUT.csv

The chain: a wall, N spring-dampers (c = 1000 N/m, d = 5 N·s/m) and N unit
masses in turn, a force stepping from 0 to 10 N at t = 0.1 on the last
mass; the step is integrated as two phases (0–0.1 and 0.1–1), where vibc
handles it as a time event.
"""
import sys

import casadi as ca

n = int(sys.argv[1])
out = sys.argv[2]
c, d, m = 1000.0, 5.0, 1.0
s = ca.SX.sym("s", n)
v = ca.SX.sym("v", n)
force = ca.SX.sym("F")
# Link i joins mass i−1 (the wall for i = 1) to mass i.
zero = ca.SX.zeros(1)
f = c * (s - ca.vertcat(zero, s[: n - 1])) + d * (v - ca.vertcat(zero, v[: n - 1]))
a = (ca.vertcat(f[1:], force) - f) / m
dae = {"x": ca.vertcat(s, v), "p": force, "ode": ca.vertcat(v, a)}
opts = {"abstol": 1e-8, "reltol": 1e-6}
times = [i / 100 for i in range(101)]
x = ca.DM.zeros(2 * n)
rows = [(0.0, 0.0, 0.0)]
for (t0, t1, value) in [(0.0, 0.1, 0.0), (0.1, 1.0, 10.0)]:
    grid = [t for t in times if t0 < t <= t1 + 1e-12]
    phase = ca.integrator("chain", "idas", dae, t0, grid, opts)
    xf = phase(x0=x, p=value)["xf"]
    rows += [(t, float(xf[0, k]), float(xf[n - 1, k])) for k, t in enumerate(grid)]
    x = xf[:, -1]
with open(out, "w") as fh:
    fh.write(f"time,m[1].s,m[{n}].s\n")
    for t, first, last in rows:
        fh.write(f"{t!r},{first!r},{last!r}\n")
