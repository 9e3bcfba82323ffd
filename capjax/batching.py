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
from capjax.execution import Execution
from capjax.types import CentroidalState, Config, Contacts, Result


def map_chunked(fn: Callable[..., dict], arrays: dict, *, chunk_size: int, progress: bool | Progress = False,
                on_chunk: Optional[Callable[[int, int, float], None]] = None, label: str = "states",
                pad_small: bool = False) -> dict:
  """``fn(**arrays)`` over leading-dim chunks of host arrays, as NumPy arrays.

  Args:
    fn: maps a dict of arrays with leading dim ``chunk`` (as keyword
      arguments) to a dict of arrays with the same leading dim.
    arrays: NumPy arrays sharing a leading dim ``N``.
    chunk_size: states per call; every call gets exactly ``min(chunk_size, N)``
      (the last chunk is padded), so a jitted ``fn`` compiles once.
    progress: ``True`` (a bar on stderr when it is a terminal) or a
      :class:`capjax._progress.Progress` to advance.
    on_chunk: called as ``on_chunk(start, n_real, seconds)`` after each chunk.
    label: the progress bar's title.
    pad_small: give every call exactly ``chunk_size`` states even when
      ``N < chunk_size`` (padded the same way), so one compiled ``fn`` serves
      every ``N``, at the price of the padding.

  Returns:
    ``fn``'s outputs for all ``N`` states, in order, padding dropped.
  """
  if chunk_size < 1:
    raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
  arrays = {k: np.asarray(v) for k, v in arrays.items()}
  n = len(next(iter(arrays.values())))
  chunk = chunk_size if pad_small else min(chunk_size, n)
  bar = Progress(n, label, unit="states") if progress is True else (progress or None)
  out = None
  try:
    for start in range(0, n, chunk):
      real = min(chunk, n - start)
      idx = np.minimum(np.arange(start, start + chunk), n - 1)
      t0 = time.perf_counter()
      res = jax.block_until_ready(fn(**{k: v[idx] for k, v in arrays.items()}))
      seconds = time.perf_counter() - t0
      leaves = {k: np.asarray(v) for k, v in res.items()}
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
  return out


def capturability_chunked(com, com_vel=None, contacts: Optional[Contacts] = None, mass=None,
                          gravity=(0.0, 0.0, -9.81), *, chunk_size: int = 100_000, config: Config = Config(),
                          execution: Execution = Execution(),
                          progress: bool | Progress = False,
                          on_chunk: Optional[Callable[[int, int, float], None]] = None) -> Result:
  """:func:`capjax.capturability` over a flat batch ``(N, ...)`` of host arrays, chunk by chunk.

  Args:
    com, com_vel, contacts, mass, gravity, config, execution: as for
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
  com, com_vel = np.asarray(com), np.asarray(com_vel)
  n = com.shape[0]
  if com.ndim != 2 or com_vel.shape != com.shape:
    raise ValueError(f"com and com_vel must both be (N, 3), got {com.shape} and {com_vel.shape}")
  arrays = {"com": com, "com_vel": com_vel, "points": contacts.points, "normals": contacts.normals,
            "mu": contacts.mu, "mask": contacts.mask}
  if contacts.tangents is not None:
    arrays["tangents"] = contacts.tangents
  if mass is not None:
    arrays["mass"] = np.broadcast_to(np.asarray(mass), (n,))

  def judge(com, com_vel, points, normals, mu, mask, tangents=None, mass=None):
    c = Contacts(points=points, normals=normals, mu=mu, mask=mask, tangents=tangents)
    return vars(capturability(com, com_vel, c, mass, gravity, config=config, execution=execution))

  bar = Progress(n, "capturability", unit="states") if progress is True else progress
  try:
    out = map_chunked(judge, arrays, chunk_size=chunk_size, progress=bar, on_chunk=on_chunk)
  finally:
    if progress is True:
      bar.close()
  return Result(**out)
