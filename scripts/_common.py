"""Helpers the scripts share: the CPU model, the machine line and a blocking timer."""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import jax


def cpu_model() -> str:
  """The CPU's model name (``/proc/cpuinfo``), or what ``platform`` knows."""
  try:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
      if line.startswith("model name"):
        return line.split(":", 1)[1].strip()
  except OSError:
    pass
  return platform.processor() or "unknown"


def machine() -> str:
  """One line naming the machine the numbers come from."""
  model = cpu_model()
  dev = ", ".join(str(d) for d in jax.devices())
  return (f"{platform.system()} {platform.machine()}, {model}, os.cpu_count() = {os.cpu_count()}, "
          f"jax {jax.__version__} on {jax.default_backend()} ({dev}), python {platform.python_version()}")


def timed(fn):
  """``(result, seconds)`` of ``fn()`` with the result ready."""
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn())
  return out, time.perf_counter() - t0
