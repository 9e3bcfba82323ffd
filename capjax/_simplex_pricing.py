"""Pivot choices of the simplex: primal pricing with its ratio test, and the dual step of the walk.

:func:`primal_choice` (Dantzig's rule, or a given pricing, or Bland's rule;
phase-1 or phase-2 costs) and :func:`dual_choice` (the dual-simplex step that
keeps a basis valid just beyond ``theta``) each return a :class:`Choice` for
one LP: the pivot ``(r, j)`` and whether one was found, none was needed, or
the LP is unbounded / infeasible, and whether it is degenerate.
:func:`pivot_tol` is the relative pivot tolerance both use.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from capjax._simplex_tableau import LP, Layout, _any, _at, _col, _not_t, _row, argmin, basic_values, rhs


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
