"""A dense, fixed-shape simplex for the 6-row parametric LPs of the paper.

Every LP capjax solves has the form

    minimize    sigma * t
    subject to  W lam + a t = b0 + theta * b1,   lam >= 0,  t free,

with ``W`` the ``(6, N)`` generator wrenches (:func:`capjax.cones.wrench_matrix`),
``sigma = +-1`` and a scalar parameter ``theta``:

* LP (25), ``ddalpha_min(alpha)``: ``t = ddalpha``, ``a = -[v; 0]``,
  ``b0 = [-g; 0]``, ``b1 = [0; g x v]``, ``theta = alpha`` (``sigma = -1`` gives
  ``ddalpha_max``);
* the static interval (Appendix A): ``t = alpha``, ``a = -b1``, ``b1 -> 0``;
* static equilibrium at one point: ``a = 0`` (no ``t`` at all).

The state is a tableau ``T`` of shape ``(8, N + 9)``: rows 0-5 are the
constraints, row 6 the phase-1 reduced costs, row 7 the phase-2 reduced costs;
columns are ``[lam (N) | t | six artificials | B^-1 b0 | B^-1 b1]``. The
artificials start the two-phase primal simplex; once a basis is optimal,
changing ``theta`` keeps it dual feasible, so the walk along ``alpha`` is repaired
by dual-simplex pivots (warm start) instead of new LPs.

``t`` is pivoted into the basis before anything else and, being free, never
leaves: its row ``t_row`` holds ``t* = rhs0 + theta rhs1``, so ``beta``, ``gamma``
and the validity interval of the current linear piece (Appendix C, eqs. 26-29)
are read off the tableau.

All functions act on one LP (vmap them); every choice is an ``argmin`` over
masked arrays and every update a rank-one outer product, so there are no
data-dependent shapes and no gathers of dynamic size. Anti-cycling: Dantzig's
rule with largest-pivot tie-breaking, switching to Bland's rule after
``Config.bland_after`` consecutive degenerate pivots.
"""

from __future__ import annotations

import functools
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


def basic_values(lp: LP, layout: Layout):
  """``(B^-1 b0, B^-1 b1)``: ``(m,)`` each, or a narrow LP's ``(m + 2,)`` (one per row of ``T``)."""
  if layout.padded:
    return lp.rhs0, lp.rhs1
  return lp.T[:layout.n_rows, layout.col_rhs0], lp.T[:layout.n_rows, layout.col_rhs1]


def rhs(lp: LP, layout: Layout, theta: jax.Array) -> jax.Array:
  """Basic values ``x_B(theta) = B^-1 (b0 + theta b1)``, ``(m,)`` (narrow: one per row of ``T``)."""
  x0, x1 = basic_values(lp, layout)
  return x0 + theta * x1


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


class Choice(NamedTuple):
  """A proposed pivot and what it means.

  Attributes:
    found: a pivot ``(r, j)`` was chosen.
    r, j: int32 pivot row and entering column.
    done: no pivot needed (primal: optimal; dual: primal feasible).
    fail: primal: unbounded (entering column, no blocking row); dual:
      infeasible (violated row, no entering column).
    degenerate: the pivot moves the objective by ~0 (counts toward Bland).
  """

  found: jax.Array
  r: jax.Array
  j: jax.Array
  done: jax.Array
  fail: jax.Array
  degenerate: jax.Array


def pivot_tol(v, cand, tol):
  """The smallest pivot magnitude accepted among the entries ``v`` where ``cand`` holds.

  Relative to the largest candidate entry (at least ``tol``): a pivot 1e-9 times
  smaller than its neighbours is rounding noise, and pivoting on it (Bland's
  rule in a degenerate vertex picks by index, not size) blows the tableau up.
  """
  return jnp.maximum(tol, 100.0 * tol * jnp.max(jnp.where(cand, jnp.abs(v), 0.0)))


def _pick(cand, dantzig, bland_order, bland, two_pass=False):
  """The first index of the smallest ``dantzig`` key among ``cand``, or of the smallest ``bland_order`` where ``bland``.

  One reduction serves both pivoting rules: the key is chosen per state before
  it, rather than both indices computed and one selected after (two reductions
  per choice, of the loop body's few dozen; docs/benchmarks.md, item 12). With
  no candidate it returns 0, as ``argmin`` of all ``inf`` does.
  """
  key = jnp.where(bland, jnp.asarray(bland_order, dantzig.dtype), dantzig)
  return argmin(jnp.where(cand, key, jnp.inf), two_pass)


def _min_ratio(ratio, cand, magnitude, order, bland, tol, two_pass=False):
  """The ratio test: the smallest ``ratio`` among ``cand``, and its index.

  Ties (within ``tol``) go to the largest pivot ``magnitude`` (numerically
  safest) under Dantzig's rule, or to the smallest ``order`` (basic or column
  index) under Bland's rule, which cannot cycle.
  """
  ratio = jnp.where(cand, ratio, jnp.inf)
  rmin = jnp.min(ratio)
  ties = cand & (ratio <= rmin + tol)
  return _pick(ties, -magnitude, order, bland, two_pass), rmin


def primal_choice(lp: LP, layout: Layout, phase1, theta, bland, tol, price=None) -> Choice:
  """Primal simplex pricing and ratio test, on phase-1 costs where ``phase1`` holds.

  ``price``: ``f(T, d) -> key`` ranking the eligible columns, smallest first
  (``d``: the reduced costs priced); ``None`` is Dantzig's rule, ``key = d``.
  Bland's rule, when on, overrides it. (``scripts/pricing_rule.py`` measures
  steepest edge through it: docs/benchmarks.md, item 15.)
  """
  T = lp.T
  pad = layout.padded
  if pad:  # one one-hot read of the row priced, not two selected after
    d = _row(T, jnp.where(phase1, layout.row_d1, layout.row_d2), layout)
  else:
    d = jnp.where(phase1, T[layout.row_d1], T[layout.row_d2])
  elig = layout.is_lam() & (d < -tol)
  any_in = _any(elig, layout)
  key = d if price is None else price(T, d)
  j = _pick(elig, key, jnp.arange(d.shape[-1]), bland, pad)  # Bland: the first eligible column
  col = _col(T, j, layout)
  x = jnp.maximum(rhs(lp, layout, theta), 0.0)
  not_t = _not_t(lp, layout)
  art_basic = layout.is_art_index(lp.basis)
  ptol = pivot_tol(col, not_t, tol)
  # A zero-valued artificial blocks in either direction: it must stay at 0.
  art_zero_block = art_basic & (x <= tol) & (jnp.abs(col) > ptol)
  pos = col > ptol
  cand = not_t & (pos | art_zero_block)
  ratio = jnp.where(art_zero_block, 0.0, x / jnp.where(pos, col, 1.0))
  r, rmin = _min_ratio(ratio, cand, jnp.abs(col), lp.basis, bland, tol, pad)
  any_out = _any(cand, layout)
  return Choice(
      found=any_in & any_out,
      r=r,
      j=j,
      done=~any_in,
      fail=any_in & ~any_out,
      degenerate=rmin <= tol,
  )


def _dual_entering(T, r, s_r, bland, tol, layout: Layout):
  """The dual ratio test for leaving row ``r`` (sign ``s_r``): ``(j, any_in, degenerate)``."""
  row = _row(T, r, layout) * s_r
  d = jnp.maximum(_row(T, layout.row_d2, layout), 0.0)
  elig = layout.is_lam() & (row < -pivot_tol(row, layout.is_lam(), tol))
  ratio = d / jnp.where(elig, -row, 1.0)
  j, rmin = _min_ratio(ratio, elig, jnp.abs(row), jnp.arange(layout.n_cols), bland, tol, layout.padded)
  return j, _any(elig, layout), rmin <= tol


def dual_choice(lp: LP, layout: Layout, theta, bland, tol, branch=None) -> Choice:
  """Dual simplex step that makes the basis valid just beyond ``theta``.

  A row is violated if its basic value is negative at ``theta + eps``: negative
  now, or zero now and decreasing with ``theta``. A basic artificial is violated
  if it is nonzero at ``theta + eps``; it must move back to 0 from either side.

  ``branch``: ``branch(pred, fn, default, *ops)``, how the ratio test (which
  only a violated row needs) is skipped where no row is violated, as
  :func:`capjax._loop.when` does in a loop kernel; ``None``: always run.
  """
  T = lp.T
  pad = layout.padded
  x0, x1 = basic_values(lp, layout)
  x = x0 + theta * x1
  not_t = _not_t(lp, layout)
  art = layout.is_art_index(lp.basis)
  now_neg = x < -tol
  # Decreasing and blocking within a few ulps of theta (zero now, in
  # particular): a piece shorter than the resolution of alpha would make no
  # progress, and a longer one must be walked before this row may leave.
  # The resolution is relative to theta: an absolute floor (4 eps (1 + |theta|))
  # let float32 skip a walkable piece of 5e-7 at alpha = 0.147, and the basis
  # the pivot gave was infeasible there (-4e-5), so the repair pivoted back and
  # forth until the cap (tests/test_degenerate.py, docs/benchmarks.md item 7).
  ulps = 4 * jnp.finfo(T.dtype).eps * jnp.abs(theta)
  dec = (x1 < -tol) & (x <= -x1 * ulps)
  art_off = (jnp.abs(x) > tol) | (jnp.abs(x1) > tol)
  violated = not_t & jnp.where(art, art_off, now_neg | dec)
  # Direction: +1 if the basic value must increase, -1 if it must decrease.
  lead = jnp.where(jnp.abs(x) > tol, x, x1)
  s = jnp.where(art & (lead > 0), -1.0, 1.0).astype(T.dtype)
  score = jnp.where(now_neg | (art & (jnp.abs(x) > tol)), 1.0 + jnp.abs(x), jnp.abs(x1) / (1.0 + jnp.abs(x1)))
  r = _pick(violated, -score, lp.basis, bland, pad)
  any_out = _any(violated, layout)
  entering = functools.partial(_dual_entering, tol=tol, layout=layout)
  ops = (T, r, _at(s, r, layout), bland)
  j, any_in, degenerate = entering(*ops) if branch is None else branch(any_out, entering, None, *ops)
  return Choice(
      found=any_out & any_in,
      r=r,
      j=j,
      done=~any_out,
      fail=any_out & ~any_in,
      degenerate=degenerate,
  )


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


# Outcomes of solve().
OPTIMAL, INFEASIBLE, UNBOUNDED, MAX_STEPS = range(4)


class Solution(NamedTuple):
  """What :func:`solve` returns for one LP.

  Attributes:
    lp: the final simplex state (optimal basis when ``status == OPTIMAL``).
    status: int32, ``OPTIMAL``, ``INFEASIBLE``, ``UNBOUNDED`` (``sigma t`` can
      decrease without bound) or ``MAX_STEPS``.
    n_pivots: int32 pivots spent.
  """

  lp: LP
  status: jax.Array
  n_pivots: jax.Array


_RUNNING = -1  # solve()'s status while it pivots


class SolveState(NamedTuple):
  """The carry of :func:`solve`'s loop (one LP; batched by vmap).

  Attributes:
    lp: the simplex state, full or narrow (``Layout.width``).
    status: int32, ``-1`` while running, then ``OPTIMAL``, ``INFEASIBLE`` or ``UNBOUNDED``.
    n_pivots: int32 pivots so far.
    degen: int32 consecutive degenerate pivots (Bland's rule after ``bland_after``).
  """

  lp: LP
  status: jax.Array
  n_pivots: jax.Array
  degen: jax.Array


def solve_start(lp: LP) -> SolveState:
  """:func:`solve`'s first carry for ``lp`` (any batch shape)."""
  i0 = jnp.zeros(jnp.shape(lp.t_row), jnp.int32)
  return SolveState(lp=lp, status=i0 + _RUNNING, n_pivots=i0, degen=i0)


def solve_live(c: SolveState, max_steps: int) -> jax.Array:
  """Whether :func:`solve_step` goes on: still running and under ``max_steps`` pivots."""
  return (c.status == _RUNNING) & (c.n_pivots < max_steps)


def solve_step(c: SolveState, layout: Layout, tol, bland_after: int) -> SolveState:
  """One pricing and pivot of :func:`solve` (one LP): a status once no pivot is left to take.

  Phase 1 ends as soon as the artificials are out, so one primal pricing
  serves both phases, as in the engine's walk.
  """
  lp = c.lp
  bland = c.degen >= bland_after
  p1 = phase1_infeasibility(lp, layout, 0.0) > 10 * tol
  pc = primal_choice(lp, layout, p1, 0.0, bland, tol)
  status = jnp.where(p1 & (pc.done | pc.fail), INFEASIBLE,
                     jnp.where(pc.fail, UNBOUNDED, jnp.where(pc.done, OPTIMAL, _RUNNING)))
  return SolveState(lp=apply(lp, pc.r, pc.j, pc.found, layout=layout), status=status.astype(jnp.int32),
                    n_pivots=c.n_pivots + pc.found.astype(jnp.int32),
                    degen=jnp.where(pc.found, jnp.where(pc.degenerate, c.degen + 1, 0), c.degen))


def solve_result(c: SolveState) -> Solution:
  """The :class:`Solution` of a final carry: ``MAX_STEPS`` where the loop was still running."""
  status = jnp.where(c.status == _RUNNING, MAX_STEPS, c.status).astype(jnp.int32)
  return Solution(lp=c.lp, status=status, n_pivots=c.n_pivots)


def solve(lp: LP, layout: Layout, tol, max_steps: int, bland_after: int) -> Solution:
  """Two-phase primal simplex on one LP at ``theta = 0``, capped at ``max_steps`` pivots.

  The non-parametric use of the tableau (the baselines' LPs): ``lp`` comes from
  :func:`init` with ``b1 = 0``. A loop of :func:`solve_step`. Vmap it for a
  batch.
  """
  c = jax.lax.while_loop(lambda c: solve_live(c, max_steps),
                         lambda c: solve_step(c, layout, tol, bland_after), solve_start(lp))
  return solve_result(c)


def primal_values(lp: LP, layout: Layout, theta=0.0) -> jax.Array:
  """The value of every ``lam`` column at ``theta`` (0 where nonbasic), ``(N,)``."""
  x = rhs(lp, layout, theta)
  cols = jnp.arange(layout.n_lam)
  return jnp.sum(jnp.where(lp.basis[:, None] == cols[None, :], x[:, None], 0.0), axis=0)
