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
