"""Imports MJX without the two lines its optional Warp backend prints when Warp is not installed.

``mujoco.mjx`` tries ``import warp`` at import and, where that fails, prints
"Failed to import warp: ..." and "Failed to import mujoco_warp: ..." to stdout
(a ``print``, not a logger, so no logging filter reaches it). capjax never uses
the Warp backend. Only those two lines of that one import are dropped; anything
else it prints passes through. The subpackages that use MJX import this first.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import sys

_DROPPED = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _quietly(run) -> None:
  """Runs ``run()`` with stdout captured, then writes back every line but Warp's two."""
  out = io.StringIO()
  with contextlib.redirect_stdout(out):
    run()
  for line in out.getvalue().splitlines(keepends=True):
    if not line.startswith(_DROPPED):
      sys.stdout.write(line)


if "mujoco.mjx" not in sys.modules:
  _quietly(lambda: importlib.import_module("mujoco.mjx"))
