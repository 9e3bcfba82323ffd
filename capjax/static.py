"""The static-equilibrium interval of the line of motion: Appendix A of the paper (stage 2).

After the walk stops at ``alpha_zv`` (C3), the points of the CoM's line
``c0 + alpha v`` where the CoM can stay at rest form an interval
``[s_min, s_max]``: the LP ``min / max alpha`` over the static equilibria
``W f = b0 - alpha b1, f >= 0`` (no acceleration). Both ends come from one
tableau: phase 1 finds a static point, phase 2 minimizes ``alpha`` (``s_min``),
then the objective row is flipped and the same tableau maximizes it
(``s_max``). A zero-velocity state runs phase 1 only (``a = 0``): is ``c0``
itself static? Where the interval is unbounded its end is ``-+max_alpha``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from capjax import simplex
from capjax._stage import Ctx, Mode, apply, batched_init, run


class Static(NamedTuple):
  """Per-state carry of the static-interval LP (Appendix A)."""

  lp: simplex.LP
  mode: jax.Array  # Mode.PRIMAL1 or Mode.PRIMAL2
  sigma: jax.Array  # +1 while minimizing alpha, -1 while maximizing
  s_min: jax.Array
  s_max: jax.Array
  feasible: jax.Array  # phase 1 found a static point
  done: jax.Array
  degen: jax.Array
  n_pivots: jax.Array
  n_iter: jax.Array
  basis_min: jax.Array  # (m,) the optimal basis where s_min was read (for its derivative)
  t_row_min: jax.Array  # the row of alpha in it


def _static_body(s: Static, feas_only, ctx: Ctx) -> Static:
  """One pivot or event of the static-interval LP (min alpha, then max alpha)."""
  lay, tol = ctx.layout, ctx.tol
  lp = s.lp
  bland = s.degen >= ctx.bland_after
  p1 = s.mode == Mode.PRIMAL1
  pc = simplex.primal_choice(lp, lay, p1, 0.0, bland, tol)
  feasible = simplex.phase1_infeasibility(lp, lay, 0.0) <= 10 * tol
  p1_end = p1 & (feasible | pc.done | pc.fail)
  p2_end = ~p1 & (pc.done | pc.fail)
  beta_n, _ = simplex.t_value(lp, lay)
  lo = s.sigma > 0
  bound = jnp.where(pc.done & lp.has_t, beta_n, jnp.where(lo, -ctx.max_alpha, ctx.max_alpha))
  flip = p2_end & lo
  row_scale = jnp.where((jnp.arange(lp.T.shape[0]) == lay.row_d2) & flip, -1.0, 1.0).astype(lp.T.dtype)
  do = pc.found & ~p1_end
  lp2 = apply(ctx, do | flip, lp, pc.r, pc.j, do, row_scale, after=beta_n)
  done = (p1_end & (~feasible | feas_only)) | (p2_end & ~lo)
  return s._replace(
      lp=lp2,
      mode=jnp.where(p1_end & feasible, Mode.PRIMAL2, s.mode).astype(jnp.int32),
      sigma=jnp.where(flip, -s.sigma, s.sigma),
      s_min=jnp.where(p2_end & lo, bound, s.s_min),
      basis_min=jnp.where(p2_end & lo, lp.basis, s.basis_min).astype(jnp.int32),
      t_row_min=jnp.where(p2_end & lo, lp.t_row, s.t_row_min).astype(jnp.int32),
      s_max=jnp.where(p2_end & ~lo, bound, s.s_max),
      feasible=jnp.where(p1_end, feasible, s.feasible),
      done=s.done | done,
      degen=jnp.where(do, jnp.where(pc.degenerate, s.degen + 1, 0), jnp.where(flip, 0, s.degen)),
      n_pivots=s.n_pivots + do.astype(jnp.int32),
      n_iter=s.n_iter + 1,
  )


def run_static(s: Static, feas_only, ctx: Ctx, cap) -> Static:
  return run(_static_body, s, lambda c: ~c.done, cap, (feas_only,), ctx, "static")


def static_interval(W_static, b0, b1, need, zero_vel, lp_walk, ctx: Ctx, cap) -> Static:
  """Stage 2 for the states ``need`` (``(B,)``; skipped where none needs it): ``s_min``, ``s_max``, feasibility.

  ``W_static`` ``(B, m, n)``, ``b0``, ``b1`` ``(B, m)``: LP (25)'s data
  without the flywheel (which cannot hold a torque at rest forever);
  ``zero_vel`` ``(B,)``: the states whose question is only whether ``c0`` is
  static. ``lp_walk``: stage 1's LPs, the shapes of the skipped stage's carry.
  """
  B = zero_vel.shape[0]
  dt = b0.dtype
  zero = jnp.zeros(B, dt)
  i0 = jnp.zeros(B, jnp.int32)

  def stage(_):
    a_static = jnp.where(zero_vel[:, None], 0.0, -b1)
    lp = batched_init(ctx.layout)(W_static, a_static, b0, jnp.zeros_like(b0), 0.0, 1.0, ctx.tol)
    s = Static(lp=lp, mode=i0 + Mode.PRIMAL1, sigma=jnp.ones(B, dt), s_min=zero, s_max=zero,
               feasible=jnp.zeros(B, bool), done=~need, degen=i0, n_pivots=i0, n_iter=i0,
               basis_min=lp.basis, t_row_min=lp.t_row)
    return run_static(s, zero_vel, ctx, cap)

  return jax.lax.cond(jnp.any(need), stage, lambda _: Static(
      lp=lp_walk, mode=jnp.zeros(B, jnp.int32), sigma=jnp.ones(B, dt), s_min=zero, s_max=zero,
      feasible=jnp.zeros(B, bool), done=jnp.ones(B, bool), degen=jnp.zeros(B, jnp.int32),
      n_pivots=jnp.zeros(B, jnp.int32), n_iter=jnp.zeros(B, jnp.int32), basis_min=lp_walk.basis,
      t_row_min=lp_walk.t_row), None)
