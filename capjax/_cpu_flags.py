"""XLA:CPU's small-loop option, set when capjax is imported, and whether it is in force.

XLA's CPU runtime runs a program as a sequence of thunks (one per fusion,
copy, conditional, ...), each a pass over its lanes plus a dispatch of about
0.1-0.35 us (docs/benchmarks.md item 4). A ``while`` whose body reads and
writes fewer than ``xla_cpu_small_while_loop_byte_threshold`` bytes (XLA's
default: 1,024) is instead compiled as one function, loop and body together.
The engine's loops are larger than 1,024 bytes, so by default each of their
iterations is dozens of thunks. With the threshold at :data:`SMALL_LOOP_BYTES`
every stage's loop over a chunk of 64 states (8 x 41 float64 tableaux) is one
function, and such chunks, whose data sit in the core's L2 cache, label
1.2-1.7x as many states per second over the 2-core CPU's two cores as chunks
of 1,024 did without it (docs/benchmarks.md item 30). At XLA's default
optimizer level results are bitwise the same with and without the option for
the same chunk.

The option is a process-wide setting of XLA (a ``--xla_backend_extra_options``
entry of ``XLA_FLAGS``), read once, when JAX starts its CPU client, so it is
added at import, before any computation, and only when ``XLA_FLAGS`` has no
``--xla_backend_extra_options`` of its own (a second one would replace the
user's). It applies to every loop of the process below that size, not only
capjax's: each then runs on one thread. ``CAPJAX_CPU_FLAGS=0`` in the
environment keeps ``XLA_FLAGS`` as it is (the engine then uses chunks of
1,024 states on the CPU, :meth:`capjax.Config.chunk`).
"""

from __future__ import annotations

import os
import re
from typing import Mapping, MutableMapping, Optional

import jax

SMALL_LOOP_BYTES = 10_000_000
_OPTION = "xla_cpu_small_while_loop_byte_threshold"
_EXTRA = "--xla_backend_extra_options"


def threshold(flags: str) -> Optional[int]:
  """The small-loop threshold [bytes] that ``flags`` (an ``XLA_FLAGS`` value) sets, or None."""
  m = re.search(rf"{_EXTRA}=\S*\b{_OPTION}=(\d+)", flags)
  return int(m.group(1)) if m else None


def apply(environ: MutableMapping[str, str]) -> bool:
  """Adds the option to ``environ["XLA_FLAGS"]`` unless it has extra options or ``CAPJAX_CPU_FLAGS=0``.

  Returns whether ``environ`` now sets a threshold of at least :data:`SMALL_LOOP_BYTES`.
  """
  flags = environ.get("XLA_FLAGS", "")
  if environ.get("CAPJAX_CPU_FLAGS", "1") != "0" and _EXTRA not in flags:
    environ["XLA_FLAGS"] = f"{flags} {_EXTRA}={_OPTION}={SMALL_LOOP_BYTES}".strip()
  return _sets(environ)


def _sets(environ: Mapping[str, str]) -> bool:
  """Whether ``environ["XLA_FLAGS"]`` sets a threshold of at least :data:`SMALL_LOOP_BYTES`."""
  return (threshold(environ.get("XLA_FLAGS", "")) or 0) >= SMALL_LOOP_BYTES


def _at_import(environ: Mapping[str, str]) -> bool:
  """Applies the option if JAX has not started a backend yet; whether it is in force."""
  # A client that already runs was started with the flags of that moment (JAX has no public query for it).
  started = getattr(jax._src.xla_bridge, "backends_are_initialized", lambda: False)  # pylint: disable=W0212
  return _sets(environ) if started() else apply(environ)


_IN_FORCE = _at_import(os.environ)


def small_loops() -> bool:
  """Whether this process's CPU client compiles the engine's loops over 64-state chunks as one function each."""
  return _IN_FORCE
