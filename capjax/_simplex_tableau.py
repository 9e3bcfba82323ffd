"""The simplex tableau of one 6-row parametric LP: its layout, its state, and every read of it.

:class:`Layout` (static) places the columns ``[lam (N) | t | m artificials |
B^-1 b0 | B^-1 b1]`` and the cost rows of an ``(m + 2, N + m + 3)`` tableau
(``m = 6``, or 7 with a flywheel), or of a loop kernel's narrow ``(m + 2,
width)`` one; :class:`LP` is the state of one LP (tableau, basis, ``t``'s
row) and :func:`narrow` converts a full one into a narrow one. The reads
(:func:`argmin`, :func:`argmax`, one-hot ``_at`` / ``_col`` / ``_row`` for a
padded layout) are the reductions every choice is made of; :func:`basic_values`,
:func:`rhs`, :func:`phase1_infeasibility`, :func:`t_value` and
:func:`piece_end` read the basis' values at a parameter ``theta``. See
:mod:`capjax.simplex` for the LPs and the method.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

N_ROWS = 6  # the paper's equality rows: force (3) and moment (3)
ROW_D1 = 6  # phase-1 reduced costs (of a 6-row tableau; Layout.row_d1 in general)
ROW_D2 = 7  # phase-2 reduced costs (Layout.row_d2)


class Layout(NamedTuple):
  """Column and row bookkeeping of a tableau for ``n_lam`` nonnegative columns and ``n_rows`` equalities (static).

  ``n_rows`` is 6 for the paper's LPs; the flywheel option of
  :class:`capjax.Config` adds a 7th (its columns are among the ``n_lam``).
  """

  n_lam: int
  n_rows: int = N_ROWS
  # Columns of a loop kernel's narrow tableau (capjax/_loop.py; 0: the
  # full tableau). It holds only the lam columns, padded with zeros to `width`
  # (a power of two: Triton takes no other shapes), and LP.rhs0 / LP.rhs1 hold
  # B^-1 b0 and B^-1 b1 beside it. The loops need no other column: t never
  # leaves the basis and the artificials never re-enter it (pricing reads lam
  # columns only), and a pivot updates each column from that column alone.
  # For two feet that is 8 x 32 instead of 8 x 64, and the basic values are
  # read directly instead of by one-hot sums. Its basis has a (dead) entry for
  # each cost row too, and every traced read below is a one-hot sum (Triton has
  # no gathers).
  width: int = 0

  @property
  def col_t(self) -> int:
    return self.n_lam

  @property
  def col_art(self) -> int:  # first artificial column
    return self.n_lam + 1

  @property
  def col_rhs0(self) -> int:
    return self.n_lam + 1 + self.n_rows

  @property
  def col_rhs1(self) -> int:
    return self.n_lam + 2 + self.n_rows

  @property
  def n_cols(self) -> int:  # columns of T
    return self.width if self.width else self.n_lam + 3 + self.n_rows

  @property
  def padded(self) -> bool:
    return self.width > 0

  @property
  def row_d1(self) -> int:  # phase-1 reduced costs
    return self.n_rows

  @property
  def row_d2(self) -> int:  # phase-2 reduced costs
    return self.n_rows + 1

  def is_lam(self):
    return jnp.arange(self.n_cols) < self.n_lam

  def is_art_index(self, j):
    return (j >= self.col_art) & (j < self.col_art + self.n_rows)


class LP(NamedTuple):
  """The simplex state of one LP.

  Attributes:
    T: ``(m + 2, N + m + 3)`` tableau for ``m`` equality rows (see the module docstring; ``m = 6`` there), or
      a narrow ``(m + 2, width)`` one of its lam columns (``Layout.width``).
    basis: ``(m,)`` int32 column index basic in each row (of the full tableau's columns either way).
    t_row: int32 row where ``t`` is basic (meaningful only if ``has_t``).
    has_t: bool, ``t`` is in the basis (False when its column vanishes).
    rhs0, rhs1: ``(m + 2,)`` ``B^-1 b0`` and ``B^-1 b1`` beside a narrow ``T``; None with the full one, whose
      columns they are.
  """

  T: jax.Array
  basis: jax.Array
  t_row: jax.Array
  has_t: jax.Array
  rhs0: jax.Array | None = None
  rhs1: jax.Array | None = None


def narrow(lp: LP, layout: Layout, width: int = 0) -> LP:
  """A full tableau's LP (any batch shape) as a narrow one: ``T``'s lam columns, the basic values apart.

  ``width=0``: not padded (``T`` has ``n_lam`` columns, ``basis`` ``m`` entries).
  Else the form of ``init(..., width=width)``: ``T`` padded with zero columns
  to ``width`` and one dead (0) basis entry per cost row. The engine's kernels
  start from ``init(..., width=...)``, which builds that LP directly; this is
  its definition (tests compare the two), and the start of the engine's
  loop kernels.
  """
  T = lp.T
  out = lp._replace(T=T[..., :layout.n_lam], rhs0=T[..., layout.col_rhs0], rhs1=T[..., layout.col_rhs1])
  if not width:
    return out
  if width < layout.n_lam:
    raise ValueError(f"width {width} is narrower than the {layout.n_lam} lam columns")
  pad = lambda x, n: jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, n)])
  return out._replace(T=pad(out.T, width - layout.n_lam), basis=pad(out.basis, 2))


def _index_of(x, best):
  """The first index of ``best`` in the last axis of ``x``, int32 (NaN matches NaN, as in ``jnp.argmin``)."""
  n = x.shape[-1]
  hit = (x == best) | (jnp.isnan(x) & jnp.isnan(best))
  return jnp.min(jnp.where(hit, jnp.arange(n, dtype=jnp.int32), n), axis=-1)


def _on_cpu(two_pass, one_pass):
  """``two_pass`` where the default backend is the CPU, ``one_pass`` elsewhere (chosen when traced).

  ``jnp.argmin`` lowers to one reduction over (value, index) pairs, which XLA's
  CPU backend runs several times slower than a plain ``min`` (on a 1,024 x 41
  batch: about 120-200 us against 15-45 us on the 2-core EPYC); a ``min`` for
  the value and a second ``min`` over the indices where it is attained give
  the same index (the first, on ties) in less time, and made the engine
  1.2-1.8x faster there (docs/benchmarks.md, item 10). The GPU keeps the
  program its numbers were measured with. Both return the same index, so the
  choice is speed only: it follows ``jax.default_backend()`` when the engine
  is traced, not ``lax.platform_dependent`` at lowering, which traced both
  branches of each of the engine's 60-70 choices (docs/benchmarks.md item 19);
  a program placed on a non-default backend gets the other, equally correct, branch.
  """
  return two_pass if jax.default_backend() == "cpu" else one_pass


def argmin(x, two_pass: bool = False) -> jax.Array:
  """``jnp.argmin(x, axis=-1)`` as int32 (the first index on ties), by two plain reductions on the CPU.

  ``two_pass``: the two reductions everywhere (a padded layout's: they lower to Triton).
  """
  two = lambda x: _index_of(x, jnp.min(x, axis=-1, keepdims=True))
  return two(x) if two_pass else _on_cpu(two, lambda x: jnp.argmin(x, axis=-1).astype(jnp.int32))(x)


def _any(mask, layout: Layout) -> jax.Array:
  """``jnp.any(mask)``; for a padded layout as a ``max`` over int32 (Triton has no boolean reductions)."""
  return jnp.max(mask.astype(jnp.int32)) > 0 if layout.padded else jnp.any(mask)


def _at(v, i, layout: Layout) -> jax.Array:
  """``v[i]`` (``i`` a traced index); for a padded layout a one-hot sum (exact: one nonzero term)."""
  if not layout.padded:
    return v[i]
  return jnp.sum(jnp.where(jnp.arange(v.shape[-1]) == i, v, jnp.zeros((), v.dtype)))


def _col(T, j, layout: Layout) -> jax.Array:
  """Column ``j`` of the constraint rows: ``(n_rows,)``, or for a padded layout ``(rows of T,)`` (one-hot)."""
  if not layout.padded:
    return T[:layout.n_rows, j]
  return jnp.sum(jnp.where(jnp.arange(T.shape[1])[None, :] == j, T, 0.0), axis=1)


def _row(T, r, layout: Layout) -> jax.Array:
  """Row ``r`` of ``T``: ``(n_cols,)``; for a padded layout by a one-hot sum."""
  if not layout.padded:
    return T[r]
  return jnp.sum(jnp.where(jnp.arange(T.shape[0])[:, None] == r, T, 0.0), axis=0)


def _not_t(lp: "LP", layout: Layout) -> jax.Array:
  """Which basis rows are constraints other than ``t``'s (a padded basis also has an entry per cost row)."""
  rows = jnp.arange(lp.basis.shape[-1])
  not_t = ~(lp.has_t & (rows == lp.t_row))
  return not_t & (rows < layout.n_rows) if layout.padded else not_t


def argmax(x) -> jax.Array:
  """``jnp.argmax(x, axis=-1)`` as int32 (for booleans the first True, else 0), by two plain reductions on the CPU."""
  if x.dtype == jnp.bool_:
    def two_pass(x):
      i = _index_of(x, True)
      return jnp.where(i == x.shape[-1], 0, i)
  else:
    two_pass = lambda x: _index_of(x, jnp.max(x, axis=-1, keepdims=True))
  return _on_cpu(two_pass, lambda x: jnp.argmax(x, axis=-1).astype(jnp.int32))(x)


def basic_values(lp: LP, layout: Layout):
  """``(B^-1 b0, B^-1 b1)``: ``(m,)`` each, or a narrow LP's ``(m + 2,)`` (one per row of ``T``)."""
  if layout.padded:
    return lp.rhs0, lp.rhs1
  return lp.T[:layout.n_rows, layout.col_rhs0], lp.T[:layout.n_rows, layout.col_rhs1]


def rhs(lp: LP, layout: Layout, theta: jax.Array) -> jax.Array:
  """Basic values ``x_B(theta) = B^-1 (b0 + theta b1)``, ``(m,)`` (narrow: one per row of ``T``)."""
  x0, x1 = basic_values(lp, layout)
  return x0 + theta * x1


def phase1_infeasibility(lp: LP, layout: Layout, theta) -> jax.Array:
  """Sum of the basic artificials' values (0 iff the basis is feasible)."""
  x = rhs(lp, layout, theta)
  art = layout.is_art_index(lp.basis)
  if layout.padded:
    art = art & (jnp.arange(lp.basis.shape[-1]) < layout.n_rows)
  return jnp.sum(jnp.where(art, jnp.abs(x), 0.0))


def t_value(lp: LP, layout: Layout):
  """``(beta, gamma)`` with ``t* = beta + gamma * theta`` on the current basis."""
  if layout.padded:
    return _at(lp.rhs0, lp.t_row, layout), _at(lp.rhs1, lp.t_row, layout)
  return lp.T[lp.t_row, layout.col_rhs0], lp.T[lp.t_row, layout.col_rhs1]


def piece_end(lp: LP, layout: Layout, theta, tol, max_theta):
  """Right end of the interval of ``theta`` on which the basis stays primal feasible.

  Returns ``(theta_bar, row)``: the first ``theta >= theta`` where a basic value
  hits 0 (eq. 29), and the blocking row (``-1`` if none: ``max_theta``).
  """
  x0, x1 = basic_values(lp, layout)
  not_t = _not_t(lp, layout)
  art = layout.is_art_index(lp.basis)
  dec = not_t & jnp.where(art, jnp.abs(x1) > tol, x1 < -tol)
  hit = jnp.where(art, theta, -x0 / jnp.where(dec, x1, -1.0))
  hit = jnp.where(dec, jnp.maximum(hit, theta), jnp.inf)
  row = argmin(hit, layout.padded)
  end = jnp.min(hit)
  # end >= theta or inf (or NaN): "< inf" is isfinite there, and lowers to Triton.
  return jnp.minimum(end, max_theta), jnp.where(end < jnp.inf, row, -1)
