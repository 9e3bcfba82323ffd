"""The two-phase primal simplex of :func:`capjax.simplex.solve` as one Pallas kernel.

``jax.vmap(simplex.solve)`` is an XLA ``while_loop`` whose carry (every
state's tableau) lives in device memory between iterations: each pivot reads
and writes the whole batch's tableaux once, at least 2.6 KB per pivot and LP in
float32 (docs/benchmarks.md, item 8: the *carry* bound). Here the same loop
runs with each block of LPs held on chip from the first pivot to the last: the
batch is read once and written once (the *I/O* bound).

It is ``simplex.solve``'s own step (:func:`simplex.solve_step`) run by
:func:`capjax._kernel_loop.masked_while`, the runner of the engine's loop
kernels, on the narrow LPs those kernels carry (``simplex.Layout.width``: the
lam columns padded to a power of two, the basic values beside them, one-hot
reads): the same pricing, ratio test, tie-breaks, Bland switch and statuses,
so its results equal ``simplex.solve``'s up to rounding (a pivot updates the
narrow LP's values with the same arithmetic as the full tableau's columns, but
the compilers may fuse it differently) and the ties such rounding can flip.
Not used by :func:`capjax.capturability`: it solves the non-parametric LPs of
:func:`simplex.solve` (``theta = 0``), for benchmarks of one LP per state
(``scripts/bench_lp_kernel.py``; docs/benchmarks.md, item 14, where it began
as a kernel of its own, which led to the engine's loop kernels).

On a GPU it lowers through Triton (``jax.experimental.pallas.triton``);
elsewhere it runs in Pallas's interpret mode (the same kernel evaluated by XLA,
for tests; slow).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from capjax import _kernel_loop, simplex


def solve(lp: simplex.LP, layout: simplex.Layout, tol: float, max_steps: int, bland_after: int, *,
          block: int | None = None, num_warps: int = 1, interpret: bool | None = None) -> simplex.Solution:
  """``jax.vmap(simplex.solve)`` over a batch of LPs, as one Pallas kernel.

  Args:
    lp: a batch of full :class:`simplex.LP` from ``jax.vmap(simplex.init)`` with
      ``b1 = 0``: ``T`` ``(B, m + 2, n_cols)``, ``basis`` ``(B, m)``, ``t_row``
      and ``has_t`` ``(B,)``.
    layout, tol, max_steps, bland_after: as for :func:`simplex.solve` (static).
    block: LPs per kernel instance (a power of two): more amortizes the
      per-instance work, fewer leaves more registers per LP. ``None``: 4, the
      fastest in float32 and float64 of 1, 2, 4 on an H200 and of 1, 4, 8, 16
      on an H100 (docs/benchmarks.md, item 29).
    num_warps: Triton warps per instance.
    interpret: run in Pallas's interpret mode; ``None``: when the default
      backend is not a GPU.

  Returns:
    A batched :class:`simplex.Solution` whose ``lp`` is narrow:
    ``simplex.narrow(lp, layout, w)`` of the final full LP, for
    ``w = _kernel_loop.pow2(layout.n_lam)`` (``T`` ``(B, m + 2, w)``, ``basis``
    ``(B, m + 2)``, ``rhs0`` / ``rhs1`` ``(B, m + 2)``).
  """
  block = 4 if block is None else block  # (masked_while checks that it is a power of two)
  T = jnp.asarray(lp.T)
  if T.ndim != 3 or T.shape[1:] != (layout.n_rows + 2, layout.n_cols):
    raise ValueError(f"lp.T must be (B, {layout.n_rows + 2}, {layout.n_cols}) for {layout}, got {T.shape}")
  width = _kernel_loop.pow2(layout.n_lam)
  narrow = layout._replace(width=width)
  live = jax.vmap(functools.partial(simplex.solve_live, max_steps=int(max_steps)))
  step = jax.vmap(functools.partial(simplex.solve_step, layout=narrow, tol=float(tol), bland_after=int(bland_after)))
  c = _kernel_loop.masked_while(live, step, simplex.solve_start(simplex.narrow(lp, layout, width)), block=block,
                                num_warps=num_warps, interpret=interpret, name="capjax_lp_solve")
  return simplex.solve_result(c)
