"""Every notebook in notebooks/ runs top to bottom at its small sizes, without an error in any cell.

Each notebook executes in a fresh python3 kernel (nbclient, ipykernel) with
``CAPJAX_NOTEBOOK_SMALL=1`` (the notebooks' first cell reads it and picks small
sizes) and ``MPLBACKEND=Agg``. The notebooks are stored without outputs; this
test writes none back. A cell that raises fails the test with the cell's
traceback; so does a notebook that runs past its timeout.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))

#: Seconds a notebook may run in CI. At the small sizes they took 30-150 s each on the 2-core machine
#: (5.4 minutes for all four), XLA compilation being most of it.
TIMEOUT = 420


def _kernel_env() -> dict:
  env = dict(os.environ)
  env.update(CAPJAX_NOTEBOOK_SMALL="1", MPLBACKEND="Agg", PYTHONWARNINGS="ignore")
  return env


def test_notebooks_exist():
  names = [p.name for p in NOTEBOOKS]
  assert names == ["01_quickstart.ipynb", "02_geometry.ipynb", "03_mjx_labelling.ipynb", "04_gradients.ipynb"]


def _execute(path: Path):
  """Runs the notebook at ``path`` in a fresh kernel; returns it with its outputs (not written back)."""
  book = nbformat.read(path, as_version=4)
  deadline = time.monotonic() + TIMEOUT
  # One limit for the whole notebook: each cell may use what the cells before it left.
  client = nbclient.NotebookClient(book, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}},
                                   timeout_func=lambda cell: max(1, int(deadline - time.monotonic())))
  client.execute(env=_kernel_env())
  return book


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path: Path):
  stored = nbformat.read(path, as_version=4)
  # Stored without outputs: what CI runs is what a reader gets, and diffs stay readable.
  assert all(not c.get("outputs") and c.get("execution_count") is None for c in stored.cells if c.cell_type == "code")
  t0 = time.perf_counter()
  try:
    book = _execute(path)
  except nbclient.exceptions.DeadKernelError:
    # The kernel died of a signal (XLA:CPU's compiler was seen to crash under load on the 2-core
    # machine, never reproducibly): run it once more. A cell
    # that raises is never retried.
    print(f"{path.name}: the kernel died; running it again")
    book = _execute(path)
  print(f"{path.name}: {time.perf_counter() - t0:.1f} s")
  errors = [o for c in book.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
  assert not errors, errors
