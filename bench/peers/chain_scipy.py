"""The mass chain of examples/mass_chain.vib with SciPy's LSODA, whole
process (see chain_casadi.py for the model and what is written).

    python chain_scipy.py N OUT.csv
"""
import sys

import numpy as np
from scipy.integrate import solve_ivp

n = int(sys.argv[1])
out = sys.argv[2]
c, d, m = 1000.0, 5.0, 1.0


def rhs(_t, x, force):
    s, v = x[:n], x[n:]
    f = c * np.diff(s, prepend=0.0) + d * np.diff(v, prepend=0.0)
    a = (np.append(f[1:], force) - f) / m
    return np.concatenate([v, a])


times = np.arange(101) / 100
x = np.zeros(2 * n)
rows = [(0.0, 0.0, 0.0)]
for t0, t1, value in [(0.0, 0.1, 0.0), (0.1, 1.0, 10.0)]:
    grid = times[(times > t0) & (times <= t1 + 1e-12)]
    sol = solve_ivp(rhs, (t0, t1), x, method="LSODA", t_eval=grid, args=(value,), rtol=1e-6, atol=1e-8)
    if not sol.success:
        sys.exit(f"LSODA failed: {sol.message}")
    rows += list(zip(sol.t, sol.y[0], sol.y[n - 1]))
    x = sol.y[:, -1]
with open(out, "w") as fh:
    fh.write(f"time,m[1].s,m[{n}].s\n")
    for t, first, last in rows:
        fh.write(f"{float(t)!r},{float(first)!r},{float(last)!r}\n")
