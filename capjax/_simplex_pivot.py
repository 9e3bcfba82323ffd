"""Pivots of the simplex tableau, and its starting tableau.

:func:`pivot` is the Gauss-Jordan pivot of a whole tableau ``T`` on ``(r,
j)``, a no-op where ``do`` is False (one rank-one update, in place once the
reads in ``after`` are done); :func:`apply` pivots an :class:`LP` (full or
narrow) and records the entering column in its basis. :func:`init` builds the
starting :class:`LP` from ``W (m, N)``, ``a``, ``b0``, ``b1`` ``(m,)``: ``t``
basic, the artificials basic in the other rows, phase-1 and phase-2 cost rows.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from capjax._simplex_tableau import LP, Layout, _at, _col, _row, argmax


def _reads_done(do, after):
  """``do``, made to depend on every array in ``after`` without changing its value.

  A loop body's other reads of the tableau (the event's ``t`` row, the piece's
  end) do not feed the pivot, so XLA cannot order them before it and keeps the
  old tableau alive beside the new one: a copy of the whole carried tableau
  per iteration (13.5% of the CPU engine's time). ``x == x or x != x`` is True
  for every float, NaN included, but XLA does not fold it, so the pivot waits
  for those reads and updates the tableau in place (docs/benchmarks.md, item 11).
  Only float leaves count: XLA folds an integer compared with itself, so such
  a leaf could not order anything and is skipped (pass the float it came with).
  """
  for x in jax.tree_util.tree_leaves(after):
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.floating):
      do = do & jnp.all((x == x) | (x != x))
  return do


def _pivot_scale(p, ok):
  """``1 / p`` where ``ok`` holds, else 0 (the pivot's rank-one update is then a no-op)."""
  return jnp.where(ok, 1.0 / jnp.where(p == 0, 1.0, p), 0.0)


def pivot(T: jax.Array, r: jax.Array, j: jax.Array, do=True, row_scale=None, after=()) -> jax.Array:
  """Gauss-Jordan pivot of the whole tableau on element ``(r, j)`` (a no-op where ``do`` is False).

  One fused pass over ``T``: the pivot column and row are read by indexing, and
  ``do`` scales the rank-one update instead of selecting a whole tableau.
  ``row_scale`` (``(rows,)``, optional) multiplies the rows first, within the
  same pass, so that pivoting a re-signed tableau needs no copy of it.
  ``after``: arrays (any pytree) computed from ``T`` that the pivot must wait
  for, so that it can overwrite ``T`` in place (see ``_reads_done``).
  """
  if row_scale is not None:
    T = T * row_scale[:, None]
  col = T[:, j]
  prow = T[r, :]
  p = col[r]
  scale = _pivot_scale(p, _reads_done(jnp.asarray(do), after) & (p != 0))
  er = (jnp.arange(T.shape[0]) == r).astype(T.dtype)
  return T - jnp.outer(col - er, prow * scale)


def _pivot_narrow(lp: LP, r, j, do, row_scale, layout: Layout) -> LP:
  """:func:`pivot` of a narrow LP (``Layout.width``): ``T`` and the basic values, the same arithmetic.

  Its kernel keeps ``T`` on chip, so there is no copy for ``after`` to avoid.
  """
  T, x0, x1 = lp.T, lp.rhs0, lp.rhs1
  if row_scale is not None:
    T, x0, x1 = T * row_scale[:, None], x0 * row_scale, x1 * row_scale
  col = _col(T, j, layout)  # every row, the cost rows too
  p = _at(col, r, layout)
  scale = _pivot_scale(p, jnp.asarray(do) & (p != 0))
  e = col - (jnp.arange(T.shape[0]) == r).astype(T.dtype)
  return lp._replace(T=T - jnp.outer(e, _row(T, r, layout) * scale), rhs0=x0 - e * (_at(x0, r, layout) * scale),
                     rhs1=x1 - e * (_at(x1, r, layout) * scale))


def init(W, a, b0, b1, theta0, sigma, tol, width: int = 0) -> LP:
  """The starting tableau: ``t`` basic, artificials basic in the other rows.

  ``t`` is pivoted in on the row where ``|a|`` is largest; the remaining rows are
  then sign-normalized at ``theta0`` so that every artificial starts >= 0 (a
  feasible phase-1 basis). The artificial of ``t``'s row is never used again.
  If ``a`` vanishes (``max |a| <= tol``), ``t`` stays out and phase 1 alone
  decides feasibility.

  Args:
    W: ``(m, N)``; a, b0, b1: ``(m,)`` (``m = 6``, or 7 with a flywheel); theta0, sigma: scalars.
    width: 0 for the full tableau; else the narrow LP of a loop kernel (:class:`Layout` ``width``, at least
      ``N``): ``T`` the lam columns padded with zero columns to ``width``, the basic values in ``rhs0`` /
      ``rhs1`` and the basis with one (dead, 0) entry per cost row, so ``m + 2`` entries each. The same values
      as :func:`narrow` of the full LP, built without it: neither the artificials' columns nor ``t``'s are
      kept (nothing reads them after this), so there is no full tableau to write, slice and write back.
  """
  n = W.shape[1]
  layout = Layout(n, W.shape[0])
  m = layout.n_rows
  dt = W.dtype
  rows = jnp.arange(m)
  basis = layout.col_art + jnp.arange(m, dtype=jnp.int32)
  r = argmax(jnp.abs(a))
  has_t = jnp.abs(a[r]) > tol
  is_t_row = has_t & (rows == r)
  # The columns carried here: the full tableau's, or the narrow LP's
  # [lam | zero padding | t | b0 | b1] (t's column only until it is pivoted in).
  if width:
    if width < n:
      raise ValueError(f"width {width} is narrower than the {n} lam columns")
    parts = [W, jnp.zeros((m, width - n), dt), a[:, None], b0[:, None], b1[:, None]]
    col_t, col_rhs0, col_rhs1 = width, width + 1, width + 2
    is_art_col = jnp.zeros(width + 3, bool)
  else:
    parts = [W, a[:, None], jnp.eye(m, dtype=dt), b0[:, None], b1[:, None]]
    col_t, col_rhs0, col_rhs1 = layout.col_t, layout.col_rhs0, layout.col_rhs1
    is_art_col = layout.is_art_index(jnp.arange(layout.n_cols))
  T = jnp.concatenate(parts, axis=1)
  T = pivot(T, r, col_t, has_t)
  basis = jnp.where(is_t_row, layout.col_t, basis).astype(jnp.int32)
  # Flip rows (except t's) with negative rhs; their artificial column is e_i,
  # so flipping the artificial's sign with the row keeps it +e_i.
  x = T[:, col_rhs0] + theta0 * T[:, col_rhs1]
  s = jnp.where(is_t_row | (x >= 0), 1.0, -1.0).astype(dt)
  T = T * s[:, None]
  # (Selections, not scatters: they fuse with the elementwise work around them.)
  # (m, cols): the artificial of each row but t's (none in the narrow columns)
  own_art = (is_art_col[None, :] & (jnp.arange(T.shape[1])[None, :] - layout.col_art == rows[:, None])
             & ~is_t_row[:, None])
  T = jnp.where(own_art, 1.0, T)
  # Phase-1 costs: 1 on the artificials of the non-t rows.
  c1 = jnp.any(own_art, axis=0).astype(dt)
  cb1 = jnp.where(is_t_row, 0.0, 1.0).astype(dt)
  d1 = c1 - cb1 @ T
  # Phase-2 costs: sigma on t, which is basic in row r.
  c2 = jnp.where(jnp.arange(T.shape[1]) == col_t, sigma, 0.0).astype(dt)
  cb2 = jnp.where(is_t_row, sigma, 0.0).astype(dt)
  d2 = c2 - cb2 @ T
  # The rhs entries of the cost rows are objective values we never read.
  T = jnp.concatenate([T, d1[None], d2[None]], axis=0)
  if not width:
    return LP(T=T, basis=basis, t_row=r, has_t=has_t)
  return LP(T=T[:, :width], basis=jnp.concatenate([basis, jnp.zeros(2, jnp.int32)]), t_row=r, has_t=has_t,
            rhs0=T[:, col_rhs0], rhs1=T[:, col_rhs1])


def apply(lp: LP, choice_r, choice_j, do, row_scale=None, after=(), layout: Layout | None = None) -> LP:
  """Pivots where ``do`` holds and records the new basic column (``row_scale``, ``after``: as in :func:`pivot`).

  ``layout``: with a narrow one (``Layout.width``), the narrow LP's pivot (``T`` and the basic values beside it).
  """
  if layout is not None and layout.padded:
    lp = _pivot_narrow(lp, choice_r, choice_j, do, row_scale, layout)
  else:
    lp = lp._replace(T=pivot(lp.T, choice_r, choice_j, do, row_scale, after))
  basis = jnp.where(do & (jnp.arange(lp.basis.shape[0]) == choice_r), choice_j, lp.basis).astype(jnp.int32)
  return lp._replace(basis=basis)
