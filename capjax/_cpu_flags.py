"""XLA:CPU's small-loop option: :func:`configure_cpu` sets it, :func:`small_loops` says whether it is asked for.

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
entry of ``XLA_FLAGS``), read once, when JAX starts its CPU client. It applies
to every loop of the process below that size, not only capjax's: each then
runs on one thread. So importing capjax changes nothing; a program that wants
the option calls :func:`capjax.configure_cpu` before it runs anything with JAX
(the ``capjax`` command line and the benchmark scripts do). It is added only
when ``XLA_FLAGS`` has no ``--xla_backend_extra_options`` of its own (a second
one would replace the user's), and not at all with ``CAPJAX_CPU_FLAGS=0``.
:meth:`capjax.Config.chunk` reads :func:`small_loops` when a program is traced:
chunks of 64 states on the CPU where ``XLA_FLAGS`` asks for the option, else
1,024. Set after JAX's CPU client started, the flag is not in force and the
64-state chunks only run slower (the labels are the same).

``configure_cpu(devices=n)`` also asks XLA for ``n`` CPU devices
(``--xla_force_host_platform_device_count``, unless ``XLA_FLAGS`` already
names a count), so that :func:`capjax.label_sharded` can give each core its
own slice of a batch: the ``capjax`` command line asks for one per core. In a
user's own process the one-line equivalent, before JAX runs anything, is
``capjax.configure_cpu(devices=os.cpu_count())``.
"""

from __future__ import annotations

import os
import re
from typing import Mapping, MutableMapping, Optional

SMALL_LOOP_BYTES = 10_000_000
_OPTION = "xla_cpu_small_while_loop_byte_threshold"
_EXTRA = "--xla_backend_extra_options"
_DEVICES = "--xla_force_host_platform_device_count"


def threshold(flags: str) -> Optional[int]:
  """The small-loop threshold [bytes] that ``flags`` (an ``XLA_FLAGS`` value) sets, or None."""
  m = re.search(rf"{_EXTRA}=\S*\b{_OPTION}=(\d+)", flags)
  return int(m.group(1)) if m else None


def apply(environ: MutableMapping[str, str], devices: Optional[int] = None) -> bool:
  """Adds the option to ``environ["XLA_FLAGS"]`` unless it has extra options or ``CAPJAX_CPU_FLAGS=0``.

  With ``devices``, also the CPU device count, unless ``XLA_FLAGS`` names one or ``CAPJAX_CPU_FLAGS=0``.
  Returns whether ``environ`` now sets a threshold of at least :data:`SMALL_LOOP_BYTES`.
  """
  if devices is not None and int(devices) < 1:
    raise ValueError(f"devices must be >= 1, got {devices}")
  if environ.get("CAPJAX_CPU_FLAGS", "1") == "0":
    return _sets(environ)
  flags = environ.get("XLA_FLAGS", "")
  if _EXTRA not in flags:
    flags = f"{flags} {_EXTRA}={_OPTION}={SMALL_LOOP_BYTES}"
  if devices is not None and _DEVICES not in flags:
    flags = f"{flags} {_DEVICES}={int(devices)}"
  environ["XLA_FLAGS"] = flags.strip()
  return _sets(environ)


def _sets(environ: Mapping[str, str]) -> bool:
  """Whether ``environ["XLA_FLAGS"]`` sets a threshold of at least :data:`SMALL_LOOP_BYTES`."""
  return (threshold(environ.get("XLA_FLAGS", "")) or 0) >= SMALL_LOOP_BYTES


def configure_cpu(environ: Optional[MutableMapping[str, str]] = None, *, devices: Optional[int] = None) -> bool:
  """Asks XLA:CPU to compile the engine's loops as one function each (the module docstring says what else).

  Call it before JAX runs its first computation in the process: it edits
  ``XLA_FLAGS`` (``os.environ`` by default), which JAX reads once.
  ``devices``: also ask for that many CPU devices (e.g. ``os.cpu_count()``, for
  :func:`capjax.label_sharded`). Returns whether the flags now ask for the
  small-loop option.
  """
  return apply(os.environ if environ is None else environ, devices)


def small_loops() -> bool:
  """Whether this process's ``XLA_FLAGS`` ask for the small-loop option (:func:`configure_cpu`)."""
  return _sets(os.environ)
