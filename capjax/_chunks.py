"""Sequential chunks of a vmapped batch inside one jitted program."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def map_chunks(fn, args, chunk: int):
  """``fn(*args)`` on a flat batch, ``chunk`` states at a time (``lax.map``).

  A vmapped while-loop runs until its slowest lane is done; chunks keep each
  loop's data in cache and let a chunk stop at its own slowest state instead
  of the batch's. The batch is padded with copies of its last state (which
  cannot lengthen a loop) and the padding dropped from the outputs.

  Args:
    fn: maps a pytree of arrays with leading dim ``B`` to one with leading dim ``B``.
    args: tuple of pytrees of arrays sharing the leading dim ``n``.
    chunk: states per chunk (static).
  """
  n = jax.tree_util.tree_leaves(args)[0].shape[0]
  if n <= chunk:
    return fn(*args)
  pad = (-n) % chunk
  padded = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]) if pad else x, args)
  chunked = jax.tree_util.tree_map(lambda x: x.reshape((-1, chunk) + x.shape[1:]), padded)
  # No jax.checkpoint around a chunk, though it would bound a gradient's memory by the chunk: on XLA:CPU
  # (jax 0.10.2) the checkpointed gradient of 8,192 states in chunks of 1,024 deadlocked on its first run
  # (docs/benchmarks.md item 20). So reverse mode keeps every chunk's residuals.
  out = jax.lax.map(lambda a: fn(*a), chunked)
  return jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:])[:n], out)
