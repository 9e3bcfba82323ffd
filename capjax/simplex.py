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

The code: :mod:`capjax._simplex_tableau` (layout, state, reads),
:mod:`capjax._simplex_pivot` (pivots, the starting tableau),
:mod:`capjax._simplex_pricing` (pivot choices); this module holds the
two-phase :func:`solve` and re-exports the rest.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from capjax._simplex_pivot import apply, init, pivot
from capjax._simplex_pricing import _pick  # noqa: F401  (tests/test_simplex.py reads simplex._pick)
from capjax._simplex_pricing import Choice, dual_choice, pivot_tol, primal_choice
from capjax._simplex_tableau import (LP, N_ROWS, ROW_D1, ROW_D2, Layout, argmax, argmin, basic_values, narrow,
                                     phase1_infeasibility, piece_end, rhs, t_value)

__all__ = [
    "N_ROWS",
    "ROW_D1",
    "ROW_D2",
    "Layout",
    "LP",
    "narrow",
    "argmin",
    "argmax",
    "basic_values",
    "rhs",
    "phase1_infeasibility",
    "t_value",
    "piece_end",
    "pivot",
    "init",
    "apply",
    "Choice",
    "pivot_tol",
    "primal_choice",
    "dual_choice",
    "OPTIMAL",
    "INFEASIBLE",
    "UNBOUNDED",
    "MAX_STEPS",
    "Solution",
    "SolveState",
    "solve_start",
    "solve_live",
    "solve_step",
    "solve_result",
    "solve",
    "primal_values",
]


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
