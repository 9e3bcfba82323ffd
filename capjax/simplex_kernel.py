"""The two-phase primal simplex of :func:`capjax.simplex.solve` as one Pallas kernel.

``jax.vmap(simplex.solve)`` is an XLA ``while_loop`` whose carry (every
state's tableau) lives in device memory between iterations: each pivot reads
and writes the whole batch's tableaux once, at least 2.6 KB per pivot and LP in
float32 (docs/benchmarks.md, item 8: the *carry* bound). This kernel runs the
same loop with each block of LPs held on chip (registers) from the first pivot
to the last: the batch is read once and written once (the *I/O* bound), the
question being how much of the difference between the two bounds a GPU shows.

It was the prototype for the engine's loop kernels (``capjax/_kernel_loop.py``,
which run the engine's own bodies on padded tableaux) and is not part of
:func:`capjax.capturability`: it solves the non-parametric LPs of
:func:`simplex.solve` (``theta = 0``), with the same pricing, ratio test,
tie-breaks, Bland switch and statuses, so its results equal ``simplex.solve``'s
up to rounding (the phase-1 infeasibility's sum order; fused multiply-adds
where the compilers differ) and the ties such rounding can flip.

On a GPU it lowers through Triton (``jax.experimental.pallas.triton``), so
every array in the kernel has power-of-two dimensions: the tableau is padded to
``(R, C)`` (rows and columns rounded up to powers of two with zeros, which no
pricing selects and no pivot changes) and the batch to a multiple of
``block``. Elsewhere it runs in Pallas's interpret mode (the same kernel
evaluated by XLA, for tests; slow). Triton lowers no value slicing and no
boolean reductions, so columns and rows are read by one-hot sums (exact: one
nonzero term) and "any" is a ``max`` over int32.

How the loop stops is a choice (``stop``), because Triton's compiler is the
constraint: on jax 0.11.2 (H100 and H200, session 28) XLA's compilation of the
kernel ended in a segmentation fault when the loop carried a scalar "any lane
running" from its body to its condition, and compiled when the condition
was a trip count alone (``scripts/pallas_probe.py``). ``"cond"`` computes that
reduction in the condition instead, ``"skip"`` runs ``max_steps`` trips with
the body under a ``lax.cond`` on it, ``"fixed"`` runs ``max_steps`` trips with
no test (lanes freeze, so every choice gives the same results).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from capjax import simplex

_RUNNING = -1
STOPS = ("cond", "skip", "fixed")


def _pow2(n: int) -> int:
  return 1 << max(0, (n - 1).bit_length())


def _first_argmin(v):
  """``simplex.argmin`` of each lane's ``v`` (``(S, N)``), as ``(S, 1)``: its two plain reductions lower to Triton."""
  return simplex._index_of(v, jnp.min(v, axis=1, keepdims=True))[:, None]


def _any(mask):
  """``jnp.any(mask, axis=1, keepdims=True)`` without a boolean reduction."""
  return jnp.max(mask.astype(jnp.int32), axis=1, keepdims=True) > 0


def _column(T, j):
  """``T[s, :, j[s]]`` for every lane ``s``: ``(S, R)``; ``j`` is a static int or ``(S, 1)``."""
  ci = jax.lax.broadcasted_iota(jnp.int32, T.shape, 2)
  j = j if isinstance(j, int) else j[:, :, None]
  return jnp.sum(jnp.where(ci == j, T, 0.0), axis=2)


def _row(T, r):
  """``T[s, r[s], :]`` for every lane ``s``: ``(S, C)``; ``r`` is a static int or ``(S, 1)``."""
  ri = jax.lax.broadcasted_iota(jnp.int32, T.shape, 1)
  r = r if isinstance(r, int) else r[:, :, None]
  return jnp.sum(jnp.where(ri == r, T, 0.0), axis=1)


def _running(status):
  """Whether any lane of ``status`` (``(S, 1)``) is still running, as a scalar bool."""
  return jnp.max((status == _RUNNING).astype(jnp.int32)) > 0


def _solve_kernel(T_ref, basis_ref, t_row_ref, has_t_ref, T_out, basis_out, status_out, n_out, *, layout, tol,
                  max_steps, bland_after, stop):
  """One block of ``S`` LPs: the loop of ``simplex.solve``, each lane frozen once its status is final."""
  m = layout.n_rows
  T = T_ref[...]
  S, R, C = T.shape
  dt = T.dtype
  ri = jax.lax.broadcasted_iota(jnp.int32, (S, R), 1)
  ci = jax.lax.broadcasted_iota(jnp.int32, (S, C), 1)
  not_t = (ri < m) & ~((has_t_ref[...] != 0) & (ri == t_row_ref[...]))
  is_lam = ci < layout.n_lam
  inf = jnp.asarray(jnp.inf, dt)

  def body(c):
    step, T, basis, status, n, degen = c
    act = status == _RUNNING
    bland = degen >= bland_after
    x = _column(T, layout.col_rhs0)  # simplex.rhs at theta = 0: the b1 column does not count
    art = (basis >= layout.col_art) & (basis < layout.col_art + m)
    phase1 = jnp.sum(jnp.where(art, jnp.abs(x), 0.0), axis=1, keepdims=True) > 10 * tol
    # simplex.primal_choice
    d = jnp.where(phase1, _row(T, layout.row_d1), _row(T, layout.row_d2))
    elig = is_lam & (d < -tol)
    j = _first_argmin(jnp.where(elig, jnp.where(bland, ci.astype(dt), d), inf))
    col = _column(T, j)
    xp = jnp.maximum(x, 0.0)
    ptol = jnp.maximum(tol, 100.0 * tol * jnp.max(jnp.where(not_t, jnp.abs(col), 0.0), axis=1, keepdims=True))
    art_zero_block = art & (xp <= tol) & (jnp.abs(col) > ptol)
    pos = col > ptol
    cand = not_t & (pos | art_zero_block)
    ratio = jnp.where(cand, jnp.where(art_zero_block, 0.0, xp / jnp.where(pos, col, 1.0)), inf)
    rmin = jnp.min(ratio, axis=1, keepdims=True)
    ties = cand & (ratio <= rmin + tol)
    r = _first_argmin(jnp.where(ties, jnp.where(bland, basis.astype(dt), -jnp.abs(col)), inf))
    any_in, any_out = _any(elig), _any(cand)
    done, fail = ~any_in, any_in & ~any_out
    new_status = jnp.where(phase1 & (done | fail), simplex.INFEASIBLE,
                           jnp.where(fail, simplex.UNBOUNDED, jnp.where(done, simplex.OPTIMAL, _RUNNING)))
    do = act & any_in & any_out
    # simplex.pivot
    er = (ri == r).astype(dt)
    p = jnp.sum(col * er, axis=1, keepdims=True)
    scale = jnp.where(do & (p != 0), 1.0 / jnp.where(p == 0, 1.0, p), 0.0)
    T = T - (col - er)[:, :, None] * (_row(T, r) * scale)[:, None, :]
    basis = jnp.where(do & (ri == r), j, basis)
    degen = jnp.where(do, jnp.where(rmin <= tol, degen + 1, 0), degen)
    status = jnp.where(act, new_status, status)
    return step + 1, T, basis, status, n + do.astype(jnp.int32), degen

  zero = jnp.zeros((S, 1), jnp.int32)
  init = (jnp.int32(0), T, basis_ref[...], zero + _RUNNING, zero, zero)
  trips = lambda c: c[0] < max_steps
  if stop == "cond":
    cond, step = lambda c: trips(c) & _running(c[3]), body
  elif stop == "skip":
    cond, step = trips, lambda c: jax.lax.cond(_running(c[3]), body, lambda c: (c[0] + 1,) + c[1:], c)
  else:
    cond, step = trips, body
  _, T, basis, status, n, _ = jax.lax.while_loop(cond, step, init)
  T_out[...] = T
  basis_out[...] = basis
  status_out[...] = jnp.where(status == _RUNNING, simplex.MAX_STEPS, status)
  n_out[...] = n


def solve(lp: simplex.LP, layout: simplex.Layout, tol: float, max_steps: int, bland_after: int, *,
          block: int | None = None, num_warps: int = 1, stop: str = "cond",
          interpret: bool | None = None) -> simplex.Solution:
  """``jax.vmap(simplex.solve)`` over a batch of LPs, as one Pallas kernel.

  Args:
    lp: a batch of :class:`simplex.LP` from ``jax.vmap(simplex.init)`` with
      ``b1 = 0``: ``T`` ``(B, m + 2, n_cols)``, ``basis`` ``(B, m)``, ``t_row``
      and ``has_t`` ``(B,)``.
    layout, tol, max_steps, bland_after: as for :func:`simplex.solve` (static).
    block: LPs per kernel instance (a power of two): more amortizes the
      per-instance work, fewer leaves more registers per LP. ``None``: 4 in
      float32, 2 in float64, the fastest of blocks 2-32 on an H100 (with
      ``num_warps=1``; docs/benchmarks.md, item 14).
    num_warps: Triton warps per instance (1 was the fastest of 1-8 there).
    stop: how a block's loop ends once all its lanes are final, one of
      :data:`STOPS` (the module's docstring says why there is a choice).
    interpret: run in Pallas's interpret mode; ``None``: when the default
      backend is not a GPU.

  Returns:
    A batched :class:`simplex.Solution` with the input's shapes.
  """
  if block is None:
    block = 4 if jnp.dtype(lp.T.dtype).itemsize <= 4 else 2
  if block < 1 or block & (block - 1):
    raise ValueError(f"block must be a power of two, got {block}")
  if stop not in STOPS:
    raise ValueError(f"stop must be one of {STOPS}, got {stop!r}")
  T = jnp.asarray(lp.T)
  if T.ndim != 3 or T.shape[1:] != (layout.n_rows + 2, layout.n_cols):
    raise ValueError(f"lp.T must be (B, {layout.n_rows + 2}, {layout.n_cols}) for {layout}, got {T.shape}")
  if interpret is None:
    interpret = jax.default_backend() != "gpu"
  B, R0, C0 = T.shape
  R, C = _pow2(R0), _pow2(C0)
  Bp = -(-B // block) * block
  # Padding: zero rows and columns (never priced, never changed by a pivot), all-zero LPs (OPTIMAL at once).
  T = jnp.pad(T, ((0, Bp - B), (0, R - R0), (0, C - C0)))
  basis = jnp.pad(jnp.asarray(lp.basis, jnp.int32), ((0, Bp - B), (0, R - layout.n_rows)), constant_values=-1)
  lane = lambda x: jnp.pad(jnp.asarray(x, jnp.int32).reshape(B, 1), ((0, Bp - B), (0, 0)))
  t_row, has_t = lane(lp.t_row), lane(lp.has_t)
  spec = lambda *shape: pl.BlockSpec((block,) + shape, lambda i: (i,) + (0,) * len(shape))
  kernel = functools.partial(_solve_kernel, layout=layout, tol=float(tol), max_steps=int(max_steps),
                             bland_after=int(bland_after), stop=stop)
  params = {}
  if not interpret:
    from jax.experimental.pallas import triton as pl_triton
    params = dict(compiler_params=pl_triton.CompilerParams(num_warps=num_warps))
  T, basis, status, n = pl.pallas_call(
      kernel,
      out_shape=(jax.ShapeDtypeStruct(T.shape, T.dtype), jax.ShapeDtypeStruct(basis.shape, jnp.int32),
                 jax.ShapeDtypeStruct((Bp, 1), jnp.int32), jax.ShapeDtypeStruct((Bp, 1), jnp.int32)),
      grid=(Bp // block,),
      in_specs=[spec(R, C), spec(R), spec(1), spec(1)],
      out_specs=(spec(R, C), spec(R), spec(1), spec(1)),
      interpret=interpret,
      **params,
  )(T, basis, t_row, has_t)
  out = lp._replace(T=T[:B, :R0, :C0], basis=basis[:B, :layout.n_rows])
  return simplex.Solution(lp=out, status=status[:B, 0], n_pivots=n[:B, 0])
