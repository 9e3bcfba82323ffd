"""Shared fixtures: float64 by default, the outside test data, oracle runs."""

import os
from pathlib import Path

import jax

# Tests compare against a float64 oracle; float32 runs cast their inputs.
jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

TESTDATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata" / "capturability_cases.npz"
SETTINGS = {"s2c": (2, True), "s2": (2, False), "s3": (3, False), "s4": (4, False)}

#: States per setting in the engine-vs-oracle comparison (the acceptance bar is 2000).
N_RANDOM = int(os.environ.get("CAPJAX_TEST_N", "2000"))


@pytest.fixture(scope="session")
def testdata():
  if not TESTDATA.exists():
    pytest.skip(f"outside test data not found at {TESTDATA}")
  return dict(np.load(TESTDATA))


# CI's crash fallback (.ci/run) reruns only the tests a crashed worker (or a
# crashed run) did not finish: with CAPJAX_TEST_PROGRESS set, every collected,
# crashed and finished test is appended to that file as it happens.
_PROGRESS = os.environ.get("CAPJAX_TEST_PROGRESS")


def pytest_collection_finish(session):
  if _PROGRESS:
    with open(_PROGRESS, "a") as f:
      f.writelines(f"collected {item.nodeid}\n" for item in session.items)


#: Memory mappings of this process past which a finished test clears JAX's caches (see below).
MAX_MAPS = int(os.environ.get("CAPJAX_TEST_MAX_MAPS", "30000"))


def _n_maps() -> int:
  try:
    with open("/proc/self/maps") as f:
      return sum(1 for _ in f)
  except OSError:  # not Linux
    return 0


@pytest.fixture(autouse=True)
def _release_compiled_programs():
  """Frees the compiled programs of a process before they exhaust its memory mappings.

  Each compiled capjax program holds about 2,600 memory mappings on XLA:CPU
  (jax 0.10.2, counted in /proc/self/maps), and Linux caps a process at
  ``vm.max_map_count`` (65,530 by default). A suite worker was seen at 62,330,
  and the tests whose workers died of SIGSEGV inside ``backend_compile`` (the
  crashes .ci/run retries) were the same three in two full runs, each passing
  alone. ``jax.clear_caches()`` frees them (8,350 mappings after 3
  compilations, 538 after clearing), at the price of compiling again what a
  later test would have reused.
  """
  yield
  if _n_maps() > MAX_MAPS:
    import gc
    jax.clear_caches()
    gc.collect()


def pytest_runtest_logreport(report):
  if not _PROGRESS:
    return
  with open(_PROGRESS, "a") as f:
    if report.failed:
      # pytest-xdist reports a test whose worker died with when="???" (and runs it
      # again in the replacement worker): a crash, not a failure of the test.
      f.write(f"{'crashed' if report.when == '???' else 'failed'} {report.nodeid}\n")
    if report.when == "teardown":
      f.write(f"done {report.nodeid}\n")


def load_script(name: str):
  """The module of ``scripts/<name>.py`` (scripts are not a package), for end-to-end tests."""
  import importlib.util
  from pathlib import Path
  path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
  spec = importlib.util.spec_from_file_location(name, path)
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  return mod
