"""How the engine runs: the settings that change only speed and memory, never the answer.

:class:`Execution` is passed beside :class:`capjax.Config` (which holds what
changes the answer): ``capjax.capturability(..., config=Config(),
execution=Execution())``. Each field's ``None`` is a default tuned per backend,
chosen from JAX's default backend when the engine is traced. The tuned
constants live here, and only here; the measurements that fitted them are in
``docs/benchmarks.md`` ("Execution defaults").
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import jax
import jax.numpy as jnp

from capjax import _cpu_flags

#: Calls of at least this many states get tail compaction by default (``Execution.compact``).
AUTO_COMPACT_FROM = {"cpu": 4096, "accelerator": 1 << 18}
#: The compaction factor of ``compact=None``.
AUTO_COMPACT = 4
#: Compaction levels of ``compact_levels=None``.
AUTO_COMPACT_LEVELS = {"cpu": 1, "accelerator": 2}
#: Sub-batches smaller than this are not gathered.
MIN_COMPACT = 8
#: Chunks on the CPU: with XLA:CPU's small-loop option (:func:`capjax.configure_cpu`), and without.
CPU_CHUNK = {True: 64, False: 1024}
#: Largest chunk on accelerators, and the smallest that memory may halve it to.
ACCELERATOR_CHUNK_MAX, ACCELERATOR_CHUNK_MIN = 1 << 20, 1024
#: A chunk's states on an accelerator take at most this many bytes (:meth:`Execution.bytes_per_state`).
ACCELERATOR_CHUNK_BYTES = 7e9
#: Device bytes per state of a compiled forward chunk as ``itemsize * (a * K + b) + c``, keyed by the flywheel
#: (XLA's buffer assignment on the CPU, ``scripts/memory.py``). Kernels count twice that.
BYTES_PER_STATE = {False: (134, 282, 212), True: (178, 706, 181)}
#: ``kernel_block=None``: states per kernel instance on a GPU (elsewhere XLA loops).
GPU_KERNEL_BLOCK = 1
#: ``kernel_warps=None``: Triton warps per kernel instance.
KERNEL_WARPS = 1


@dataclasses.dataclass(frozen=True)
class Execution:
  """Static execution settings of the engine (hashable: a jit static argument). ``None``: tuned per backend.

  None of them changes a result bit on a given backend, except where noted:
  they choose how a batch is split and how each stage's loop runs.

  Attributes:
    chunk_size: states per sequential chunk of a large batch (a ``lax.map``
      inside the one jitted program; each chunk's loops stop at its own
      slowest state). ``None``: on the CPU 64 where XLA compiles each loop as
      one function (:func:`capjax.configure_cpu`), else 1,024; on
      accelerators the largest power of two up to 2**20 whose states take at
      most 7 GB (:meth:`bytes_per_state`). A different chunk may round
      differently (a chunk solved outside ``lax.map`` compiles on its own).
    compact: tail compaction of the loops, a factor ``k`` (0: off). Once at
      most ``chunk / k`` states still run a stage's loop, they are gathered
      into a batch of that size (and, with ``compact_levels=2``, again at
      ``chunk / k**2``; no batch under 8 states), so the tail of slow states
      costs only its lanes. Each loop is compiled once per size: a first call
      compiles longer. ``None``: 4 for calls of at least 4,096 states on the
      CPU and 2**18 on accelerators, else off.
    compact_levels: 1 or 2 gathers per loop; ``None``: 1 on the CPU, 2 on
      accelerators.
    kernel_block: 0: each stage's loop is an XLA ``while_loop`` over the
      chunk. A power of two ``k``: each loop is one Pallas kernel in which
      every ``k`` states iterate on chip until those ``k`` are done
      (``compact`` is then unused); the same steps as the XLA loops, results
      equal up to rounding of the kernels' one-hot reads. Made for GPUs
      (Triton); elsewhere it runs in Pallas's interpret mode, slowly (for
      tests). Not with a flywheel (its 9-row tableau has no power-of-two
      shape): those use XLA loops. ``None``: 1 on a GPU, else 0. It follows
      JAX's default backend when traced: a call placed on the CPU while a
      GPU is the default backend needs ``kernel_block=0``.
    kernel_warps: Triton warps per kernel instance; ``None``: 1.

  Measurements behind each default: ``docs/benchmarks.md``, "Execution defaults".
  """

  chunk_size: Optional[int] = None
  compact: Optional[int] = None
  compact_levels: Optional[int] = None
  kernel_block: Optional[int] = None
  kernel_warps: Optional[int] = None

  def check(self) -> None:
    """Raises ``ValueError`` for a setting out of its range."""
    if self.compact not in (None, 0) and not (isinstance(self.compact, int) and self.compact >= 2):
      raise ValueError(f"Execution.compact must be None (auto), 0 (off) or a factor >= 2, got {self.compact!r}")
    if not (self.compact_levels is None or (type(self.compact_levels) is int and self.compact_levels in (1, 2))):
      raise ValueError(f"Execution.compact_levels must be None (auto), 1 or 2, got {self.compact_levels!r}")
    k = self.kernel_block
    if k is not None and not (isinstance(k, int) and k >= 0 and k & (k - 1) == 0):
      raise ValueError(f"Execution.kernel_block must be None (auto), 0 (off) or a power of two, got {k!r}")
    w = self.kernel_warps
    if w is not None and not (isinstance(w, int) and w >= 1):
      raise ValueError(f"Execution.kernel_warps must be an int >= 1, got {w!r}")

  @property
  def warps(self) -> int:
    """The ``kernel_warps`` in force."""
    return KERNEL_WARPS if self.kernel_warps is None else self.kernel_warps

  def kernel(self, dtype: Any = None, backend: Optional[str] = None, flywheel: bool = False) -> int:
    """The ``kernel_block`` in force (0: XLA loops); the same for both dtypes; ``backend``: JAX's default."""
    del dtype
    if flywheel:
      return 0
    if self.kernel_block is not None:
      return self.kernel_block
    return GPU_KERNEL_BLOCK if (backend or jax.default_backend()) == "gpu" else 0

  def compact_sizes(self, chunk: int, total: Optional[int] = None) -> tuple:
    """Sub-batch sizes for the loops' tails in a chunk of ``chunk`` states (of ``total`` in the call)."""
    where = "cpu" if jax.default_backend() == "cpu" else "accelerator"
    k = self.compact
    if k is None:
      k = AUTO_COMPACT if (total or chunk) >= AUTO_COMPACT_FROM[where] else 0
    levels = self.compact_levels or AUTO_COMPACT_LEVELS[where]
    return tuple(chunk // k ** i for i in range(1, levels + 1) if k >= 2 and chunk // k ** i >= MIN_COMPACT)

  def bytes_per_state(self, dtype: Any, k: int, kernel: bool = False, flywheel: bool = False) -> int:
    """Device memory [bytes] per state of a forward call with ``k`` contact points, in ``dtype``.

    The compiled chunk's arguments, outputs and temporaries; a batch of ``n``
    states in chunks of ``m`` needs about ``m * bytes_per_state`` plus its own
    inputs and outputs. ``kernel``: the loops run as kernels (a loose bound:
    twice that). A derivative's program holds more.
    """
    a, b, c = BYTES_PER_STATE[bool(flywheel)]
    return (2 if kernel else 1) * (jnp.dtype(dtype).itemsize * (a * k + b) + c)

  def chunk(self, dtype: Any = None, k: Optional[int] = None, backend: Optional[str] = None,
            flywheel: bool = False) -> int:
    """The chunk size in force for states in ``dtype`` with ``k`` contact points.

    Without ``dtype`` and ``k`` (programs other than the engine's): 2**20 on
    accelerators. ``backend``: ``"cpu"``, ``"gpu"``, ... (default: JAX's
    default backend).
    """
    if self.chunk_size is not None:
      return self.chunk_size
    if (backend or jax.default_backend()) == "cpu":
      return CPU_CHUNK[_cpu_flags.small_loops()]
    chunk = ACCELERATOR_CHUNK_MAX
    if dtype is not None and k is not None:
      size = self.bytes_per_state(dtype, k, self.kernel(dtype, backend, flywheel) > 0, flywheel)
      while chunk > ACCELERATOR_CHUNK_MIN and chunk * size > ACCELERATOR_CHUNK_BYTES:
        chunk //= 2
    return chunk
