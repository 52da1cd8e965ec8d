"""The example notebook, examples/python_study.ipynb, executed end to end
by nbclient in this environment's kernel: every cell runs, and its
asserts (closed forms derived in the notebook) hold. Run by `make test`
(tests/cli/python.rs) in target/venv.
"""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK = ROOT / "examples" / "python_study.ipynb"


def test_the_example_notebook_runs_end_to_end(monkeypatch):
    # The kernel draws inline, as in Jupyter (the harness sets Agg).
    monkeypatch.delenv("MPLBACKEND", raising=False)
    nbformat = pytest.importorskip("nbformat")  # in tests/requirements.txt: runs under make test
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    # Stored without outputs: what is committed is the source.
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "closed form X = " in text
    # The plots were drawn (matplotlib's inline backend gives PNGs).
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 2
