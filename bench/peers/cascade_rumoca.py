"""Rumoca (PyPI) compiling bench/models/cascade.vib with N lags, whole
process: what `vibc flatten bench/models/cascade.vib --set N=… --stage
reduced` does, to the point where the model's states are known.

    python cascade_rumoca.py N

Rumoca reads N from the file, so the model is written with N's default
replaced into a temporary file first (a few kB: inside the time measured).
"""
import math
import os
import re
import sys
import tempfile

import rumoca

n = int(sys.argv[1])
here = os.path.dirname(os.path.abspath(__file__))
with open(os.path.join(here, "..", "models", "cascade.vib")) as fh:
    text = re.sub(r"parameter Integer N = \d+", f"parameter Integer N = {n}", fh.read())
with tempfile.TemporaryDirectory() as tmp:
    path = os.path.join(tmp, "Cascade.mo")
    with open(path, "w") as fh:
        fh.write(text)
    model = rumoca.Session().load(path, model="Cascade")
    # Rumoca keeps arrays whole: `x` is one state of size N.
    states = sum(math.prod(v.dims or [1]) for v in model.states)
if states != n:
    sys.exit(f"Rumoca found {states} states, not {n}")
print(f"{states} states")
