"""capjax._cpu_flags: XLA:CPU's small-loop option, set by capjax.configure_cpu, and the chunk that follows it."""

import json
import os
import subprocess
import sys

import pytest

from capjax import _cpu_flags

OPTION = f"--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold={_cpu_flags.SMALL_LOOP_BYTES}"


def test_threshold_reads_the_option_among_others():
  assert _cpu_flags.threshold("") is None
  assert _cpu_flags.threshold("--xla_backend_optimization_level=0") is None
  assert _cpu_flags.threshold(OPTION) == _cpu_flags.SMALL_LOOP_BYTES
  flags = "--a=1 --xla_backend_extra_options=foo=2,xla_cpu_small_while_loop_byte_threshold=77"
  assert _cpu_flags.threshold(flags) == 77


@pytest.mark.parametrize("environ, flags, on", [
    ({}, OPTION, True),
    ({"XLA_FLAGS": "--xla_backend_optimization_level=0"}, f"--xla_backend_optimization_level=0 {OPTION}", True),
    # The user's own extra options are kept as they are: a second entry would replace them.
    ({"XLA_FLAGS": "--xla_backend_extra_options=foo=1"}, "--xla_backend_extra_options=foo=1", False),
    ({"XLA_FLAGS": "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=100"},
     "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=100", False),
    ({"CAPJAX_CPU_FLAGS": "0"}, None, False),
    ({"CAPJAX_CPU_FLAGS": "0", "XLA_FLAGS": OPTION}, OPTION, True),
])
def test_apply(environ, flags, on):
  env = dict(environ)
  assert _cpu_flags.apply(env) is on
  assert env.get("XLA_FLAGS") == flags


DEVICES = "--xla_force_host_platform_device_count"


@pytest.mark.parametrize("environ, flags", [
    ({}, f"{OPTION} {DEVICES}=4"),
    # A count the user set is theirs.
    ({"XLA_FLAGS": f"{DEVICES}=2"}, f"{DEVICES}=2 {OPTION}"),
    ({"CAPJAX_CPU_FLAGS": "0"}, None),
])
def test_configure_cpu_asks_for_cpu_devices(environ, flags):
  env = dict(environ)
  _cpu_flags.configure_cpu(env, devices=4)
  assert env.get("XLA_FLAGS") == flags
  with pytest.raises(ValueError, match="devices"):
    _cpu_flags.configure_cpu({}, devices=0)


_CHILD = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import os
before = dict(os.environ)
import capjax
assert dict(os.environ) == before, "importing capjax changed the environment"
if sys.argv[1] == "on":
  capjax.configure_cpu()
from capjax import _cpu_flags, scenarios
s = scenarios.random_multi_contact(jax.random.PRNGKey(5), 256, 2)
config = capjax.Config(chunk_size=64)
run = jax.jit(lambda s: capjax.capturability(s.com, s.com_vel, s.contacts, s.mass, config=config))
compiled = run.lower(s).compile()
hlo = compiled.as_text()
r = compiled(s)
leaves = {k: np.asarray(v).tolist() for k, v in vars(r).items()}
json.dump({"small_loops": _cpu_flags.small_loops(), "chunk": capjax.Config().chunk(),
           "small_calls": hlo.count('xla_cpu_small_call="true"'), "result": leaves}, sys.stdout)
"""


def _child(mode, **env):
  # XLA's defaults, not the suite's (conftest.py turns LLVM's optimizer off, and at that level the one
  # function per loop and the thunks round differently).
  base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "CAPJAX_CPU_FLAGS")}
  out = subprocess.run([sys.executable, "-c", _CHILD, mode], env={**base, **env}, capture_output=True, text=True,
                       timeout=600, check=True)
  return json.loads(out.stdout)


def test_configure_cpu_sets_the_option_the_import_does_not_and_results_do_not_change():
  """In a fresh process, at XLA's default optimizer level: every result leaf bitwise the same."""
  on = _child("on")
  off = _child("off")
  assert on["small_loops"] and on["chunk"] == 64
  assert not off["small_loops"] and off["chunk"] == 1024
  # Every stage's loop over the chunk is one function with the option, none without it.
  assert on["small_calls"] >= 6 and off["small_calls"] == 0
  assert on["result"] == off["result"]
