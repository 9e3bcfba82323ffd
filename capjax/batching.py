"""Batches larger than device memory: host-side chunks through one compiled program.

:func:`capturability_chunked` streams NumPy inputs of any length through
:func:`capjax.capturability` in equal chunks (the last one padded with copies
of the last state, which cannot lengthen a vmapped loop set by its slowest
lane), so one compilation serves the whole run and only one chunk lives on the
device at a time. Results come back as NumPy arrays in the caller's order; no
state is dropped or duplicated.
"""

from __future__ import annotations

import time
from typing import Callable, Optional

import jax
import numpy as np

from capjax._progress import Progress
from capjax.capturability import capturability
from capjax.types import CentroidalState, Config, Contacts, Result


def capturability_chunked(com, com_vel=None, contacts: Optional[Contacts] = None, mass=None,
                          gravity=(0.0, 0.0, -9.81), *, chunk_size: int = 100_000, config: Config = Config(),
                          progress: bool | Progress = False,
                          on_chunk: Optional[Callable[[int, int, float], None]] = None) -> Result:
  """:func:`capjax.capturability` over a flat batch ``(N, ...)`` of host arrays, chunk by chunk.

  Args:
    com, com_vel, contacts, mass, gravity, config: as for
      :func:`capjax.capturability`, with one leading batch dim ``N`` (or a
      :class:`CentroidalState`); ``gravity`` is ``(3,)``.
    chunk_size: states per device call.
    progress: ``True`` (a bar on stderr when it is a terminal) or a
      :class:`capjax._progress.Progress` to advance.
    on_chunk: called as ``on_chunk(start, n_real, seconds)`` after each chunk.

  Returns:
    A :class:`Result` of NumPy arrays with leading dim ``N``.
  """
  if isinstance(com, CentroidalState):
    com, com_vel, contacts, mass = com.com, com.com_vel, com.contacts, com.mass
  if chunk_size < 1:
    raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
  com, com_vel = np.asarray(com), np.asarray(com_vel)
  n = com.shape[0]
  if com.ndim != 2 or com_vel.shape != com.shape:
    raise ValueError(f"com and com_vel must both be (N, 3), got {com.shape} and {com_vel.shape}")
  fields = {"points": contacts.points, "normals": contacts.normals, "mu": contacts.mu, "mask": contacts.mask}
  if contacts.tangents is not None:
    fields["tangents"] = contacts.tangents
  fields = {k: np.asarray(v) for k, v in fields.items()}
  mass = None if mass is None else np.broadcast_to(np.asarray(mass), (n,))
  chunk = min(chunk_size, n)
  bar = Progress(n, "capturability", unit="states") if progress is True else (progress or None)
  out = None
  try:
    for start in range(0, n, chunk):
      real = min(chunk, n - start)
      idx = np.minimum(np.arange(start, start + chunk), n - 1)
      c = Contacts(points=fields["points"][idx], normals=fields["normals"][idx], mu=fields["mu"][idx],
                   mask=fields["mask"][idx], tangents=fields["tangents"][idx] if "tangents" in fields else None)
      t0 = time.perf_counter()
      res = jax.block_until_ready(capturability(com[idx], com_vel[idx], c, None if mass is None else mass[idx],
                                                gravity, config=config))
      seconds = time.perf_counter() - t0
      leaves = {k: np.asarray(v) for k, v in vars(res).items()}
      if out is None:
        out = {k: np.empty((n,) + v.shape[1:], v.dtype) for k, v in leaves.items()}
      for k, v in leaves.items():
        out[k][start:start + real] = v[:real]
      if on_chunk is not None:
        on_chunk(start, real, seconds)
      if bar is not None:
        bar.update(real)
  finally:
    if progress is True and bar is not None:
      bar.close()
  return Result(**out)
