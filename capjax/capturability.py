"""Algorithms 1-2 of the paper: the walk along alpha, the static interval, the margin.

A batch is judged in up to five stages, each a ``while_loop`` with a fixed cap
(``Config.max_iterations``) over a carry pytree, in the manner of MJX's solver.
Every iteration of a stage does, for every state still running, one simplex
pivot or one event of the algorithm, through a ``vmap``-ped per-state body;
a state that has finished idles. A stage that no state of the batch needs
is skipped (``lax.cond``).

1. **Walk** (Algorithm 1): two-phase simplex for LP (25) at ``alpha = 0``, then
   the pieces of ``ddalpha_min`` integrated in closed form (:mod:`capjax.integrate`),
   the basis repaired by dual-simplex pivots at each breakpoint (warm start).
   Ends in C1, C2, or a stop at ``alpha_zv`` (C3); an unbounded LP means the CoM
   stops at once.
2. **Static** (Appendix A): after a stop, ``s_min`` then ``s_max`` from one
   tableau (minimize, flip the objective, go on). Zero-velocity states run
   phase 1 of the static LP at ``alpha = 0`` here. Decides C3.1 / C3.2 / C3.3.
3. **Walk back** (C3.2 only, Algorithm 2): ``ddalpha_max`` from ``alpha = 0`` up to
   ``s_min``.
4. **Margin** (C3.2.1 only): the stage-1 tableau, repaired to ``alpha = s_min`` by
   dual pivots, gives ``-ddalpha_min(s_min)``.
5. **Reversals** (C3.3 only, the paper's suggestion): from a stop beyond the
   static interval, walks again with the velocity reversed, at most
   ``Config.max_reversals`` times, on a compact sub-batch of those states.

All LPs are built in units where ``|g| = 1`` and with moments about the initial
CoM, so every tableau entry is O(1) and the result does not depend on where
the world origin is.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from capjax import _kernel_loop, cones, integrate, simplex
from capjax._chunks import map_chunks
from capjax.types import CentroidalState, Config, Contacts, Result, Status

PRIMAL1, PRIMAL2, DUAL = range(3)

# Internal outcomes of a walk (0 = running).
_RUN, _C1, _C2, _STOP, _UNBOUNDED, _TIMEOUT = range(6)


class _Walk(NamedTuple):
  """Per-state carry of a walk along alpha (Algorithms 1 and 2)."""

  lp: simplex.LP
  mode: jax.Array  # PRIMAL1, PRIMAL2 or DUAL
  alpha: jax.Array  # position along v, also the LP parameter theta [m]
  dalpha: jax.Array  # speed along v [m/s]
  time: jax.Array  # elapsed time [s]
  acc: jax.Array  # ddalpha at the stop [m/s^2] (set with _STOP)
  degen: jax.Array  # consecutive degenerate pivots
  out: jax.Array  # outcome, _RUN while running
  n_pivots: jax.Array
  n_pieces: jax.Array
  n_iter: jax.Array
  # The walk's discrete path, replayed differentiably (see _replay_walk):
  bases: jax.Array  # (P, m) int32 basis of each integrated piece (m = 6, or 7 with a flywheel)
  blocks: jax.Array  # (P,) int32 row whose basic value ends the piece
  kinds: jax.Array  # (P,) int32 how the piece ended: _END_*


# How an integrated piece ended.
_END_BREAK, _END_STOP, _END_C1, _END_OTHER = range(4)


class _Static(NamedTuple):
  """Per-state carry of the static-interval LP (Appendix A)."""

  lp: simplex.LP
  mode: jax.Array  # PRIMAL1 or PRIMAL2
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


class _Ctx(NamedTuple):
  """Static numbers shared by the per-state bodies."""

  layout: simplex.Layout
  tol: float
  max_alpha: float
  bland_after: int
  compact: tuple = ()  # sub-batch sizes of the loops' tails (see _masked_while)
  pieces: int = 0  # Config.max_pieces (the walk's records may be padded beyond it)
  kernel: int = 0  # Config.kernel_block: states per loop kernel instance (0: XLA loops)
  warps: int = 1  # Config.kernel_warps

  @property
  def branch(self):
    """:func:`_when` for this context, as a ``branch(pred, fn, default, *ops)`` for ``simplex``'s choices."""
    return functools.partial(_when, self)


def _when(ctx: _Ctx, pred, fn, default, *ops):
  """``fn(*ops)``, needed only where ``pred`` holds: a kernel's block skips it when no state needs it.

  (:func:`capjax._kernel_loop.when`.) An XLA loop steps a whole chunk, in
  which some state nearly always needs each part: there it runs ``fn``, the
  program it ran before the kernels' branches (docs/benchmarks.md, item 28).
  """
  return _kernel_loop.when(pred, fn, default, *ops) if ctx.kernel else fn(*ops)


def _apply(ctx: _Ctx, pred, lp, r, j, do, row_scale=None, after=()):
  """``simplex.apply`` (a pivot where ``do``, rows rescaled by ``row_scale``), run only where ``pred`` needs it.

  ``after`` (what a full tableau's pivot waits for, ``simplex.pivot``) is
  dropped for the kernels' narrow LPs, whose pivot reads none.
  """
  after = () if ctx.layout.padded else after
  fn = lambda lp, r, j, do, row_scale, after: simplex.apply(lp, r, j, do, row_scale, after=after, layout=ctx.layout)
  return _when(ctx, pred, fn, lambda lp, *_: lp, lp, r, j, do, row_scale, after)


class _Event(NamedTuple):
  """The integration of a walk's current piece (one state): what ``_walk_body`` does at an event."""

  beta_n: jax.Array  # t* = beta_n + gamma_n alpha on the basis, in units of |g|
  gamma_n: jax.Array
  a0: jax.Array  # ddalpha at the start of the piece [m/s^2]
  gamma: jax.Array  # its slope [1/s^2]
  end: jax.Array  # where the basis stops being feasible
  block: jax.Array  # the row that blocks there
  piece: integrate.Piece  # the piece integrated up to end (or C1's alpha_star, or target)
  c1_now: jax.Array  # Algorithm 1's C1 holds at the start of the piece (always False for Algorithm 2)
  c1_end: jax.Array  # C1 (Algorithm 2: s_min reached) at the end of the piece
  out: jax.Array  # the walk's outcome if the piece is the last: _STOP, _C1, or _RUN
  kind: jax.Array  # how the piece ended: _END_*


def _event(lp, alpha, dalpha, g_norm, target, is_min: bool, ctx: _Ctx) -> _Event:
  """Integrates the current piece of ``ddalpha_min`` / ``ddalpha_max`` from ``alpha`` at speed ``dalpha``."""
  lay, tol = ctx.layout, ctx.tol
  beta_n, gamma_n = simplex.t_value(lp, lay)
  a0 = g_norm * (beta_n + gamma_n * alpha)
  gamma = g_norm * gamma_n
  end, block = simplex.piece_end(lp, lay, alpha, tol, ctx.max_alpha)
  if is_min:
    # Algorithm 1, C1: the deceleration is gone for good, now or at alpha_star.
    c1_now = (gamma >= 0) & (a0 >= -tol * g_norm)
    trunc = (gamma > 0) & (a0 < 0)
    alpha_star = alpha - a0 / jnp.where(trunc, gamma, 1.0)
    c1_end = trunc & (alpha_star <= end)
    end_eff = jnp.where(c1_end, alpha_star, end)
  else:
    # Algorithm 2 succeeds once alpha reaches s_min.
    c1_now = jnp.zeros((), bool)
    c1_end = target <= end
    end_eff = jnp.minimum(end, target)
  p = integrate.piece(dalpha, a0, gamma, jnp.maximum(end_eff - alpha, 0.0))
  # C1 / reaching s_min at the end of the piece; no stop and no end at all
  # cannot happen in exact arithmetic: call it divergence (C1).
  at_end = ~p.stopped & (c1_end | (end_eff >= ctx.max_alpha))
  out = jnp.where(p.stopped, _STOP, jnp.where(at_end, _C1, _RUN))
  if is_min:
    out = jnp.where(c1_now, _C1, out)
  kind = jnp.where(p.stopped, _END_STOP, jnp.where(c1_end, _END_C1, jnp.where(at_end, _END_OTHER, _END_BREAK)))
  i32 = lambda x: jnp.asarray(x, jnp.int32)
  return _Event(beta_n=beta_n, gamma_n=gamma_n, a0=a0, gamma=gamma, end=end, block=i32(block), piece=p,
                c1_now=c1_now, c1_end=c1_end, out=i32(out), kind=i32(kind))


def _walk_body(w: _Walk, g_norm, target, is_min: bool, ctx: _Ctx, primal_only: bool = False) -> _Walk:
  """One pivot or one event of a walk; ``target`` caps alpha (``s_min`` for Algorithm 2).

  Each part (primal pricing, dual pricing, the event, the pivot, the records)
  is computed only where the state needs it (:func:`_when`); that changes
  what a kernel computes, not its results (bitwise the XLA loops' on the GPUs
  measured, docs/benchmarks.md item 28).

  ``primal_only``: the walk's two-phase start alone (its primal pivots at
  ``alpha = 0``; no dual pricing, event or record). A state whose phase 2 is
  optimal turns DUAL without a step and without counting an iteration, so
  the full body, run next, takes the step this one would have taken in the
  same iteration: the same pivots and events, the same ``n_iter``.
  """
  lay, tol = ctx.layout, ctx.tol
  lp = w.lp
  bland = w.degen >= ctx.bland_after
  i32 = lambda x: jnp.asarray(x, jnp.int32)
  # Phase 1 is over once the artificials are out (its reduced costs then only
  # hold rounding, and pivoting on them can wander off, as seen in float32);
  # knowing that first lets one primal pricing serve phase 1 or phase 2, and a
  # state pass from phase 1 through phase 2 to the dual repair in one iteration.
  p1 = (w.mode == PRIMAL1) & (simplex.phase1_infeasibility(lp, lay, w.alpha) > 10 * tol)
  pc = _when(ctx, w.mode != DUAL, lambda lp, p1, alpha, bland: simplex.primal_choice(lp, lay, p1, alpha, bland, tol),
             None, lp, p1, w.alpha, bland)
  infeasible = p1 & (pc.done | pc.fail)
  in_p2 = ~p1 & (w.mode != DUAL)
  unbounded = in_p2 & pc.fail
  use_p = (p1 | in_p2) & pc.found
  if primal_only:
    handoff = in_p2 & pc.done
    ended = jnp.where(~use_p & unbounded, _UNBOUNDED, jnp.where(~use_p & infeasible, _C2, w.out))
    return w._replace(
        lp=_apply(ctx, use_p, lp, pc.r, pc.j, use_p),
        mode=i32(jnp.where(use_p, jnp.where(p1, PRIMAL1, PRIMAL2), jnp.where(handoff, DUAL, w.mode))),
        degen=jnp.where(use_p, jnp.where(pc.degenerate, w.degen + 1, 0), w.degen),
        out=i32(ended),
        n_pivots=w.n_pivots + use_p.astype(jnp.int32),
        n_iter=w.n_iter + (~handoff).astype(jnp.int32))
  in_dual = (w.mode == DUAL) | (in_p2 & pc.done)
  dc = _when(ctx, in_dual, lambda lp, alpha, bland: simplex.dual_choice(lp, lay, alpha, bland, tol, ctx.branch),
             None, lp, w.alpha, bland)
  infeasible = infeasible | (in_dual & dc.fail)
  ready = in_dual & dc.done

  used = in_dual & dc.found
  r = jnp.where(use_p, pc.r, dc.r)
  j = jnp.where(use_p, pc.j, dc.j)
  do = use_p | used
  degenerate = jnp.where(use_p, pc.degenerate, dc.degenerate)
  mode = jnp.where(use_p & p1, PRIMAL1, jnp.where(use_p, PRIMAL2, DUAL))

  # The event (no pivot, a primal feasible basis): integrate the current piece.
  step = ready & ~do
  ev = _when(ctx, step, functools.partial(_event, is_min=is_min, ctx=ctx), None, lp, w.alpha, w.dalpha, g_norm,
             target)
  p = ev.piece
  move = step & ~ev.c1_now if is_min else step  # a piece is integrated (and recorded)
  end_now = ~do & (unbounded | infeasible)
  ended = jnp.where(end_now, jnp.where(unbounded, _UNBOUNDED, _C2), jnp.where(step, ev.out, w.out))
  out = jnp.where(do, w.out, ended)

  def record(bases, blocks, kinds, basis, n_pieces, move, step, c1_now, block, kind):
    P = ctx.pieces or bases.shape[0]
    slot = (jnp.arange(bases.shape[0]) == jnp.minimum(n_pieces, P - 1)) & move
    kinds = jnp.where(slot, kind, kinds)
    if is_min:
      # C1 at the start of a piece: the last piece's breakpoint is where
      # ddalpha_min reached 0. That coincidence is common (the pyramid's
      # generator weights at a corner cancel as the horizontal force does), and
      # there the end moves like the zero of ddalpha_min, not like the
      # breakpoint: with the data perturbed either way the walk still ends where
      # ddalpha_min = 0. The replay follows that zero.
      last = (jnp.arange(bases.shape[0]) == n_pieces - 1) & step & c1_now & (kinds == _END_BREAK)
      kinds = jnp.where(last, _END_C1, kinds)
    return (jnp.where(slot[:, None], basis[None, :], bases), jnp.where(slot, block, blocks), kinds)

  bases, blocks, kinds = _when(ctx, step, record, lambda *a: a[:3], w.bases, w.blocks, w.kinds, lp.basis,
                               w.n_pieces, move, step, ev.c1_now, ev.block, ev.kind)
  # The pivot (a no-op where not do); a full tableau's waits for the event's reads (simplex.pivot's after).
  lp = _apply(ctx, do, lp, r, j, do, after=(ev.beta_n, ev.gamma_n, ev.end))
  return w._replace(
      lp=lp,
      mode=i32(jnp.where(do, mode, jnp.where(step, DUAL, w.mode))),
      alpha=jnp.where(move, w.alpha + p.du, w.alpha),
      dalpha=jnp.where(move, p.dalpha, w.dalpha),
      time=jnp.where(move, w.time + p.dt, w.time),
      acc=jnp.where(step, ev.a0 + ev.gamma * p.du, w.acc),
      degen=jnp.where(do, jnp.where(degenerate, w.degen + 1, 0), w.degen),
      out=i32(out),
      n_pivots=w.n_pivots + do.astype(jnp.int32),
      n_pieces=w.n_pieces + move.astype(jnp.int32),
      n_iter=w.n_iter + 1,
      bases=bases,
      blocks=blocks,
      kinds=kinds,
  )


def _static_body(s: _Static, feas_only, ctx: _Ctx) -> _Static:
  """One pivot or event of the static-interval LP (min alpha, then max alpha)."""
  lay, tol = ctx.layout, ctx.tol
  lp = s.lp
  bland = s.degen >= ctx.bland_after
  p1 = s.mode == PRIMAL1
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
  lp2 = _apply(ctx, do | flip, lp, pc.r, pc.j, do, row_scale, after=beta_n)
  done = (p1_end & (~feasible | feas_only)) | (p2_end & ~lo)
  return s._replace(
      lp=lp2,
      mode=jnp.where(p1_end & feasible, PRIMAL2, s.mode).astype(jnp.int32),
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


def _new_walk(lp, speed, running, ctx: _Ctx) -> _Walk:
  """A walk's carry at ``alpha = 0``; with kernels its ``ctx.pieces`` records are padded to a power of two."""
  z = jnp.zeros_like(speed)
  i0 = jnp.zeros(speed.shape, jnp.int32)
  slots = _kernel_loop.pow2(ctx.pieces) if ctx.kernel else ctx.pieces
  rec = jnp.zeros(speed.shape + (slots,), jnp.int32)
  return _Walk(lp=lp, mode=i0 + PRIMAL1, alpha=z, dalpha=speed, time=z, acc=z, degen=i0,
               out=jnp.where(running, _RUN, _C1).astype(jnp.int32), n_pivots=i0, n_pieces=i0, n_iter=i0,
               bases=jnp.zeros(speed.shape + (slots, lp.basis.shape[-1]), jnp.int32), blocks=rec, kinds=rec)


def _replay_walk(W, a, b0, b1, g_norm, speed, target, w: _Walk, t_row, layout: simplex.Layout, max_alpha, is_min):
  """Recomputes one state's min-walk from its recorded bases, differentiably.

  The loop decides the discrete path (the basis of every piece and how each
  piece ended); here each piece's ``beta``, ``gamma`` (eq. 28) and breakpoint
  (eq. 29) are solved again from the original data on that basis, and the
  pieces integrated again in closed form. Derivatives thus flow through the
  final optimal bases and the integration, never through pivot choices.

  For Algorithm 2's walk (``is_min`` False) a piece that ended by reaching
  ``target`` (``s_min``) ends there.

  Returns ``(alpha, dalpha, time, acc)`` at the end of the recorded pieces.
  """
  dt = W.dtype
  M = _tableau_columns(W, a)
  rhs = jnp.stack([b0, b1], axis=1)

  def one(carry, k):
    alpha, dalpha, time, acc = carry
    basis = w.bases[k]
    x, ok = _basic_solution(M, rhs, basis)
    beta_n, gamma_n = x[t_row, 0], x[t_row, 1]
    a0 = g_norm * (beta_n + gamma_n * alpha)
    gamma = g_norm * gamma_n
    blk = jnp.maximum(w.blocks[k], 0)
    x0b, x1b = x[blk, 0], x[blk, 1]
    art = layout.is_art_index(basis[blk])
    end_break = jnp.where(art | (x1b == 0), alpha, -x0b / jnp.where(x1b == 0, -1.0, x1b))
    kind = w.kinds[k]
    end_c1 = alpha - a0 / jnp.where(gamma == 0, 1.0, gamma) if is_min else target
    end = jnp.where(kind == _END_BREAK, end_break, jnp.where(kind == _END_C1, end_c1, max_alpha))
    p = integrate.piece(dalpha, a0, gamma, jnp.maximum(end - alpha, 0.0))
    new = (alpha + p.du, p.dalpha, time + p.dt, a0 + gamma * p.du)
    active = (k < w.n_pieces) & ok
    return jax.tree_util.tree_map(lambda n, o: jnp.where(active, n, o), new, carry), None

  z = jnp.zeros((), dt)
  (alpha, dalpha, time, acc), _ = jax.lax.scan(one, (z, speed, z, z), jnp.arange(w.bases.shape[0]))
  return alpha, dalpha, time, acc




def _walk_path(data, w: _Walk, t_row, layout: simplex.Layout, max_alpha, pieces: int, is_min=True):
  """A walk's end ``(alpha, dalpha, time, acc)``: the loop's values, the replay's derivatives.

  ``data`` = ``(W, a, b0, b1, g_norm, speed, target)`` batched (``target`` is
  ``s_min`` for Algorithm 2's walk, unused by a min-walk). The replay runs only
  when a derivative is asked for, so plain labelling pays nothing for it. It
  reads the first ``pieces`` records and ``layout.n_rows`` entries of each
  recorded basis (a kernel's carry pads both).
  """
  m = layout.n_rows
  w = w._replace(bases=w.bases[:, :pieces, :m], blocks=w.blocks[:, :pieces], kinds=w.kinds[:, :pieces])
  replay = functools.partial(_replay_batch, layout=layout, max_alpha=max_alpha, is_min=is_min)
  return _loop_values(replay, (w.alpha, w.dalpha, w.time, w.acc), data, (w, t_row))


def _replay_batch(data, aux, layout, max_alpha, is_min):
  w, t_row = aux
  replay = jax.vmap(_replay_walk, in_axes=(0,) * 9 + (None, None, None))
  return replay(*data, w, t_row, layout, max_alpha, is_min)


def _tableau_columns(W, a):
  """The constraint columns ``[W, a, I]`` of a tableau (one state), artificials last."""
  return jnp.concatenate([W, a[:, None], jnp.eye(W.shape[0], dtype=W.dtype)], axis=1)


def _basic_solution(M, rhs, basis):
  """``(x, ok)``: ``x = B^-1 rhs`` for the columns ``basis`` of ``M`` (:func:`_tableau_columns`).

  A basis the loop used is nonsingular (``ok``); the guard only keeps padding
  and other lanes finite.
  """
  Bk = M[:, basis]
  ok = jax.lax.stop_gradient(jnp.abs(jnp.linalg.det(Bk)) > 1e-30)
  return jnp.linalg.solve(jnp.where(ok, Bk, jnp.eye(M.shape[0], dtype=M.dtype)), rhs), ok


def _s_min_and_margin_32(W_static, W, a_static, a_walk, b0, b1, g_norm, basis_s, t_row_s, basis_w, t_row_w):
  """``(s_min, -ddalpha_min(s_min))`` of one state from the two final bases (C3.2.1).

  ``s_min`` is the static LP's optimal ``t`` on the basis where it was read; the
  margin is the walk LP's ``-(beta + gamma s_min)`` on stage 4's repaired basis.
  (``W_static`` is ``W`` without the flywheel, where there is one.)
  """
  s_min = _basic_solution(_tableau_columns(W_static, a_static), b0, basis_s)[0][t_row_s]
  x, _ = _basic_solution(_tableau_columns(W, a_walk), jnp.stack([b0, b1], axis=1), basis_w)
  return s_min, -g_norm * (x[t_row_w, 0] + x[t_row_w, 1] * s_min)


def _c32_path(data, aux):
  return jax.vmap(_s_min_and_margin_32)(*data, *aux)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _loop_values(fn, values, data, aux):
  """``values`` (computed by the loops) with the derivatives of ``fn(data, aux)``, its differentiable recomputation.

  ``aux`` holds the discrete path (bases, rows); only ``data`` carries tangents.
  """
  del fn, data, aux
  return jax.tree_util.tree_map(jax.lax.stop_gradient, values)


@_loop_values.defjvp
def _loop_values_jvp(fn, primals, tangents):
  values, data, aux = primals
  out = _loop_values(fn, values, data, aux)
  _, tan = jax.jvp(lambda d: fn(d, aux), (data,), (tangents[1],))
  return out, tan


def walk_lp_data(contacts: Contacts, com, v, g_hat, flywheel=None):
  """The data of LP (25) along the unit direction ``v``, in units where ``|g| = 1``, moments about ``com``.

  ``min / max ddalpha  s.t.  W f + ddalpha a = b0 + alpha b1,  f >= 0`` (the
  equalities are the CoM's Newton-Euler equations with ``ddc = ddalpha v``;
  the tableau's columns are ``[W, a]``).

  With ``flywheel`` (``(...)``: the bound on each component of the angular
  momentum's rate, over ``m |g|``, in m), the moment rows may also take a rate
  ``sum_j mu_j r_j`` over the 8 vertices ``r_j`` of that box, and a 7th row
  ``sum_j mu_j + s = 1`` (``mu, s >= 0``) makes it any point of the box.

  Args:
    contacts: ``(..., K)`` contacts; com, v, g_hat: ``(..., 3)``; flywheel: ``(...)`` or None.

  Returns:
    ``(W (..., m, n), a (..., m), b0 (..., m), b1 (..., m))``: ``m, n = 6, 4K``,
    or ``7, 4K + 9`` with a flywheel (its 8 vertices and the slack last).
  """
  z3 = jnp.zeros_like(v)
  W, a = cones.wrench_matrix(contacts, com), -jnp.concatenate([v, z3], -1)
  b0, b1 = jnp.concatenate([-g_hat, z3], -1), jnp.concatenate([z3, jnp.cross(g_hat, v)], -1)
  if flywheel is None:
    return W, a, b0, b1
  dt = W.dtype
  corners = jnp.asarray([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)], dt).T  # (3, 8)
  fw = jnp.asarray(flywheel, dt)[..., None, None]
  batch = W.shape[:-2]
  cols = jnp.concatenate([jnp.zeros(batch + (3, 9), dt),
                          jnp.concatenate([fw * corners, jnp.zeros(batch + (3, 1), dt)], -1)], -2)  # (..., 6, 9)
  row = jnp.concatenate([jnp.zeros(batch + (1, W.shape[-1]), dt), jnp.ones(batch + (1, 9), dt)], -1)
  W7 = jnp.concatenate([jnp.concatenate([W, cols], -1), row], -2)
  one, zero = jnp.ones(batch + (1,), dt), jnp.zeros(batch + (1,), dt)
  return W7, jnp.concatenate([a, zero], -1), jnp.concatenate([b0, one], -1), jnp.concatenate([b1, zero], -1)


def _batched_init(layout: simplex.Layout):
  """``simplex.init`` over a batch of LPs (shared ``theta0``, ``sigma``, ``tol``), narrow where ``layout`` is."""
  return jax.vmap(functools.partial(simplex.init, width=layout.width), in_axes=(0, 0, 0, 0, None, None, None))


def _without_flywheel(W, K: int):
  """``W`` of :func:`walk_lp_data` with the flywheel's rates set to 0 (its columns then only fill the 7th row)."""
  return W.at[..., 3:6, 4 * K:].set(0.0) if W.shape[-2] > simplex.N_ROWS else W


def _solve_batch(com, com_vel, contacts: Contacts, gravity, mass, invalid, config: Config, compact=()) -> Result:
  """Judges a flat batch ``(B, ...)`` of states."""
  dt = com.dtype
  tol = config.tol(dt)
  K = contacts.points.shape[-2]
  has_fw = config.angular_momentum_rate_max > 0
  layout = simplex.Layout(4 * K + 9, simplex.N_ROWS + 1) if has_fw else simplex.Layout(4 * K)
  kernel = config.kernel(dt)
  # Kernels carry narrow LPs (simplex.Layout.width), built so by init.
  lay = layout._replace(width=_kernel_loop.pow2(layout.n_lam)) if kernel else layout
  ctx = _Ctx(layout=lay, tol=tol, max_alpha=config.max_alpha, bland_after=config.bland_after,
             compact=compact, pieces=config.max_pieces, kernel=kernel, warps=config.kernel_warps)
  cap = config.max_iterations
  P = config.max_pieces
  g_norm = jnp.linalg.norm(gravity, axis=-1)
  g_hat = gravity / g_norm[:, None]
  # The norm's derivative at 0 is 0/0: take it of a nonzero stand-in there.
  v2 = jnp.sum(com_vel * com_vel, axis=-1)
  speed = jnp.where(v2 > 0, jnp.sqrt(jnp.where(v2 > 0, v2, 1.0)), 0.0)
  zero_vel = speed <= config.zero_velocity_tol
  ex = jnp.array([1.0, 0.0, 0.0], dt)
  v = jnp.where(zero_vel[:, None], ex, com_vel / jnp.where(zero_vel, 1.0, speed)[:, None])
  flywheel = config.angular_momentum_rate_max / (mass * g_norm) if has_fw else None
  W_d, a_walk_d, b0_d, b1_d = walk_lp_data(contacts, com, v, g_hat, flywheel)
  W_static_d = _without_flywheel(W_d, K)
  # The loops only decide the discrete path: no derivatives through pivots.
  sg = jax.lax.stop_gradient
  W, b0, b1, a_walk, g_norm_d, speed_d = sg(W_d), sg(b0_d), sg(b1_d), sg(a_walk_d), g_norm, speed
  W_static = sg(W_static_d)
  g_norm, speed = sg(g_norm), sg(speed)
  init = _batched_init(lay)
  B = com.shape[0]
  zero = jnp.zeros(B, dt)
  i0 = jnp.zeros(B, jnp.int32)

  # Stage 1: Algorithm 1.
  walk_on = ~invalid & ~zero_vel
  lp_walk = init(W, a_walk, b0, b1, 0.0, 1.0, tol)
  w = _run_walk(_new_walk(lp_walk, speed, walk_on, ctx), g_norm, zero + config.max_alpha, True, ctx, cap, split=True)
  w = w._replace(out=jnp.where(w.n_pieces > P, _TIMEOUT, w.out).astype(jnp.int32))
  stopped = walk_on & ((w.out == _STOP) | (w.out == _UNBOUNDED))

  # Stage 2: the static interval (and static equilibrium of zero-velocity states).
  need_static = stopped | (zero_vel & ~invalid)

  def static_stage(_):
    a_static = jnp.where(zero_vel[:, None], 0.0, -b1)
    lp = init(W_static, a_static, b0, jnp.zeros_like(b0), 0.0, 1.0, tol)
    s = _Static(lp=lp, mode=i0 + PRIMAL1, sigma=jnp.ones(B, dt), s_min=zero, s_max=zero,
                feasible=jnp.zeros(B, bool), done=~need_static, degen=i0, n_pivots=i0, n_iter=i0,
                basis_min=lp.basis, t_row_min=lp.t_row)
    return _run_static(s, zero_vel, ctx, cap)

  st = jax.lax.cond(jnp.any(need_static), static_stage, lambda _: _Static(
      lp=lp_walk, mode=jnp.zeros(B, jnp.int32), sigma=jnp.ones(B, dt), s_min=zero, s_max=zero,
      feasible=jnp.zeros(B, bool), done=jnp.ones(B, bool), degen=jnp.zeros(B, jnp.int32),
      n_pivots=jnp.zeros(B, jnp.int32), n_iter=jnp.zeros(B, jnp.int32), basis_min=lp_walk.basis,
      t_row_min=lp_walk.t_row), None)
  static_timeout = need_static & ~st.done
  alpha_zv = w.alpha
  tol_a = tol * (1.0 + jnp.abs(alpha_zv))
  in_s = st.feasible & (st.s_min - tol_a <= alpha_zv) & (alpha_zv <= st.s_max + tol_a)
  beyond = st.feasible & (alpha_zv > st.s_max + tol_a)
  c32 = stopped & st.done & st.feasible & ~in_s & ~beyond

  # Stage 3: Algorithm 2 for C3.2.
  def back_stage(_):
    lp = init(W, a_walk, b0, b1, 0.0, -1.0, tol)
    return _run_walk(_new_walk(lp, speed, c32, ctx), g_norm, st.s_min, False, ctx, cap)

  wb = jax.lax.cond(jnp.any(c32), back_stage, lambda _: _new_walk(lp_walk, speed, jnp.zeros(B, bool), ctx), None)
  reached = c32 & ((wb.out == _C1) | (wb.out == _UNBOUNDED))  # _C1 here: reached s_min moving
  c322 = c32 & (wb.out == _STOP)

  # Stage 4: the margin -ddalpha_min(s_min) of C3.2.1, from stage 1's tableau.
  # The repair neither reads nor writes the walk's records: one slot each, not
  # carried through its loop (a kernel would load and store them all).
  w1 = w._replace(bases=w.bases[:, :1], blocks=w.blocks[:, :1], kinds=w.kinds[:, :1])

  def margin_stage(_):
    m = w1._replace(mode=jnp.full(B, DUAL, jnp.int32), alpha=st.s_min, out=jnp.where(reached, _RUN, _C1),
                    n_iter=jnp.zeros(B, jnp.int32))
    return _run_repair(m, ctx, cap)

  wm = jax.lax.cond(jnp.any(reached), margin_stage, lambda _: w1, None)
  beta_m, gamma_m = jax.vmap(simplex.t_value, in_axes=(0, None))(wm.lp, lay)
  margin_32 = jnp.where(wm.out == _UNBOUNDED, config.max_margin, -g_norm * (beta_m + gamma_m * st.s_min))

  # The main walk's end with the replay's derivatives (values: the loop's).
  r_alpha, r_dalpha, r_time, r_acc = _walk_path((W_d, a_walk_d, b0_d, b1_d, g_norm_d, speed_d, zero), w,
                                                lp_walk.t_row, layout, config.max_alpha, P)

  # Stage 5: C3.3, the paper's suggestion: restart from the stop with the
  # velocity reversed, up to config.max_reversals times. The restarts start
  # where the main walk stopped, so their derivatives chain through its replay.
  c33 = stopped & st.done & beyond
  rev_in = (contacts, com + r_alpha[:, None] * v, -v, alpha_zv - st.s_max, alpha_zv - st.s_min, r_time, g_hat,
            g_norm_d, flywheel)
  rev_fn = lambda x, alive: _reversals(*x[:6], alive, *x[6:], ctx, cap, P, config.max_reversals)
  rev = _on_few(c33, rev_fn, rev_in, _Reversal(code=i0, margin=zero, com=jnp.zeros_like(com),
                                               com_vel=jnp.zeros_like(com), time=zero, n_pivots=i0, n_pieces=i0))

  # Verdicts.
  S = Status
  status = jnp.select(
      [invalid, zero_vel, w.out == _TIMEOUT, w.out == _C1, w.out == _C2, static_timeout, ~st.feasible, in_s,
       beyond & (rev.code == _REV_TIMEOUT), beyond & (rev.code == _REV_CAPTURABLE),
       beyond & (rev.code == _REV_FALLS), beyond, (wb.out == _TIMEOUT) | (reached & (wm.out == _TIMEOUT)), reached,
       c322, wb.out == _C2],
      [S.INVALID_INPUT, S.ZERO_VELOCITY, S.MAX_ITERATIONS, S.C1, S.C2, S.MAX_ITERATIONS, S.NO_STATIC_REGION,
       jnp.where(w.out == _UNBOUNDED, S.UNBOUNDED_DECELERATION, S.C3_1), S.MAX_ITERATIONS, S.C3_3_CAPTURABLE,
       S.C3_3_NOT_CAPTURABLE, S.C3_3, S.MAX_ITERATIONS, S.C3_2_1, S.C3_2_2, S.C2],
      S.MAX_ITERATIONS).astype(jnp.int32)
  capturable = ((status == S.C3_1) | (status == S.C3_2_1) | (status == S.UNBOUNDED_DECELERATION)
                | (status == S.C3_3_CAPTURABLE) | ((status == S.ZERO_VELOCITY) & st.feasible))
  is_rev = (status == S.C3_3_CAPTURABLE) | (status == S.C3_3_NOT_CAPTURABLE)
  margin = jnp.select(
      [status == S.C1, status == S.C2, status == S.C3_1, status == S.UNBOUNDED_DECELERATION, status == S.C3_2_1,
       is_rev],
      [-w.dalpha, -jnp.where(c32, wb.dalpha, w.dalpha), -w.acc, jnp.full(B, config.max_margin, dt), margin_32,
       rev.margin],
      0.0)
  back = c32
  # Derivatives of the main path (C1, C2, C3.1) through the replayed walk;
  # the values stay those of the loop.
  main = ((status == S.C1) | (status == S.C2) | (status == S.C3_1)) & ~back
  margin = jnp.where(main, jnp.where(status == S.C3_1, -r_acc, -r_dalpha), margin)
  w = w._replace(alpha=jnp.where(main, r_alpha, w.alpha), dalpha=jnp.where(main, r_dalpha, w.dalpha),
                 time=jnp.where(main, r_time, w.time))
  # C3.2 likewise: s_min from the static LP's final basis, Algorithm 2's walk
  # replayed up to it, and C3.2.1's margin on stage 4's basis.
  a_static_d = jnp.where(zero_vel[:, None], 0.0, -b1_d)
  s_min, margin_32_d = _loop_values(
      _c32_path, (st.s_min, margin_32), (W_static_d, W_d, a_static_d, a_walk_d, b0_d, b1_d, g_norm_d),
      (st.basis_min[:, :layout.n_rows], st.t_row_min, wm.lp.basis[:, :layout.n_rows], wm.lp.t_row))
  b_alpha, b_dalpha, b_time, _ = _walk_path((W_d, a_walk_d, b0_d, b1_d, g_norm_d, speed_d, s_min), wb, wb.lp.t_row,
                                            layout, config.max_alpha, P, False)
  c321 = (status == S.C3_2_1) & (wm.out != _UNBOUNDED)
  margin = jnp.where(c321, margin_32_d, jnp.where(back & (status == S.C2), -b_dalpha, margin))
  wb = wb._replace(alpha=jnp.where(back, b_alpha, wb.alpha), dalpha=jnp.where(back, b_dalpha, wb.dalpha),
                   time=jnp.where(back, b_time, wb.time))
  alpha_end = jnp.where(status == S.C3_2_1, s_min, jnp.where(back, wb.alpha, w.alpha))
  dalpha_end = jnp.where((status == S.C1) | (status == S.C2) | (status == S.MAX_ITERATIONS),
                         jnp.where(back, wb.dalpha, w.dalpha), 0.0)
  zero_out = invalid | zero_vel
  alpha_end = jnp.where(zero_out, 0.0, alpha_end)
  dalpha_end = jnp.where(zero_out, 0.0, dalpha_end)
  stop_time = jnp.where(zero_out, 0.0, jnp.where(back, wb.time, jnp.where(is_rev, rev.time, w.time)))
  # After reversals the end is off the initial line's forward ray: report it
  # along the original v (dalpha_end may then be negative).
  final_com = jnp.where(is_rev[:, None], rev.com, com + alpha_end[:, None] * v)
  final_com_vel = jnp.where(is_rev[:, None], rev.com_vel, dalpha_end[:, None] * v)
  alpha_end = jnp.where(is_rev, jnp.sum((rev.com - com) * v, -1), alpha_end)
  dalpha_end = jnp.where(is_rev, jnp.sum(rev.com_vel * v, -1), dalpha_end)
  has_s = st.done & st.feasible & stopped
  return Result(
      capturable=capturable,
      # The sign is the label's: rounding must not push a margin across 0.
      margin=jnp.where(zero_out, 0.0, jnp.where(capturable, jnp.maximum(margin, 0.0), jnp.minimum(margin, 0.0))),
      status=status,
      alpha_end=alpha_end,
      dalpha_end=dalpha_end,
      final_com=final_com,
      final_com_vel=final_com_vel,
      stop_time=stop_time,
      s_min=jnp.where(has_s, st.s_min, 0.0),
      s_max=jnp.where(has_s, st.s_max, 0.0),
      n_pivots=(w.n_pivots + st.n_pivots + wb.n_pivots + jnp.where(reached, wm.n_pivots - w.n_pivots, 0)
                + rev.n_pivots),
      n_pieces=w.n_pieces + wb.n_pieces + rev.n_pieces,
  )


def _on_few(mask, fn, inputs, empty, size=None):
  """``fn(inputs, alive)`` for the states where ``mask`` holds, run on compact sub-batches.

  Rare stages (C3.3 restarts) would otherwise run a whole loop over every lane
  of a chunk for the sake of one or two. The states in ``mask`` are gathered,
  in order, into groups of ``size``; ``fn`` runs on each group that holds any
  (a ``scan`` over the groups, each step a ``lax.cond``), and its per-state
  outputs are scattered back; states outside ``mask`` keep their entry of
  ``empty``, a whole batch's output of ``fn``'s structure (built by the caller:
  ``jax.eval_shape(fn, ...)`` would trace ``fn``'s loops a second time,
  docs/benchmarks.md item 19).

  One ``fn`` serves every count of such states, so its loops are compiled
  once (a second branch for the whole batch would double this stage's share
  of the compile time); a chunk where many states need the stage runs their
  groups one after the other.
  """
  B = mask.shape[0]
  size = size or max(8, B // 16)
  if size >= B:
    return fn(inputs, mask)
  n_groups = -(-B // size)
  # The states of mask first (in order), then B: padding, dropped by the scatter.
  order = jnp.nonzero(mask, size=n_groups * size, fill_value=B)[0]
  count = jnp.sum(mask)

  def group(out, g):
    def run(out):
      idx = jax.lax.dynamic_slice(order, (g * size,), (size,))
      sub = jax.tree_util.tree_map(lambda x: x[jnp.minimum(idx, B - 1)], inputs)
      res = fn(sub, idx < B)
      return jax.tree_util.tree_map(lambda z, o: z.at[idx].set(o, mode="drop"), out, res)

    return jax.lax.cond(g * size < count, run, lambda out: out, out), None

  out, _ = jax.lax.scan(group, empty, jnp.arange(n_groups))
  return out


_REV_NONE, _REV_CAPTURABLE, _REV_FALLS, _REV_UNRESOLVED, _REV_TIMEOUT = range(5)


class _Reversal(NamedTuple):
  """Outcome of the C3.3 restarts, per state (``code`` is a ``_REV_*``)."""

  code: jax.Array
  margin: jax.Array
  com: jax.Array  # (B, 3) where the last walk ended [m]
  com_vel: jax.Array  # (B, 3) its velocity there [m/s]
  time: jax.Array
  n_pivots: jax.Array
  n_pieces: jax.Array


def _reversals(contacts, origin, direction, lo, hi, time, alive, g_hat, g_norm, flywheel, ctx: _Ctx, cap, P,
               n_rev) -> _Reversal:
  """Restarts a stop beyond the static interval with the velocity reversed (C3.3).

  At such a stop every feasible acceleration points back towards the interval
  (0 is infeasible and the walk was decelerating), so the min-walk of the
  reversed line, started at rest, applies the least acceleration towards the
  interval and the largest deceleration inside it. It stops inside the
  interval (capturable), ends in C1 / C2, or overshoots beyond its far side,
  and then the next restart reverses again.

  Args:
    origin, direction: ``(B, 3)`` the stop and the reversed direction.
    lo, hi: ``(B,)`` the static interval in the reversed line's coordinate.
    time: ``(B,)`` time already elapsed; alive: ``(B,)`` states in C3.3.
    flywheel: ``(B,)`` or None, as in :func:`walk_lp_data`.
  """
  B = origin.shape[0]
  dt = origin.dtype
  zero = jnp.zeros(B, dt)
  i0 = jnp.zeros(B, jnp.int32)
  code = jnp.where(alive, _REV_UNRESOLVED, _REV_NONE).astype(jnp.int32)
  out = _Reversal(code=code, margin=zero, com=origin, com_vel=jnp.zeros_like(origin), time=time, n_pivots=i0,
                  n_pieces=i0)
  init = _batched_init(ctx.layout)
  sg = jax.lax.stop_gradient

  def restart(carry, _):
    # A scan, not a Python loop: the restart's walk and replay are compiled
    # once, whatever max_reversals is (each unrolled copy added 9-17 s of
    # XLA:CPU compilation on the 2-core EPYC, docs/benchmarks.md item 6).
    out, c_r, v_r, lo_r, hi_r, live = carry
    data = walk_lp_data(contacts, c_r, v_r, g_hat, flywheel)

    start = lambda: init(*(sg(x) for x in data), 0.0, 1.0, ctx.tol)

    def walk(_):
      return _run_walk(_new_walk(start(), zero, live, ctx), sg(g_norm), zero + ctx.max_alpha, True, ctx, cap)

    def skip(_):
      lp = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(start))
      return _new_walk(lp, zero, jnp.zeros(B, bool), ctx)

    wr = jax.lax.cond(jnp.any(live), walk, skip, None)
    # The loop's values with the replay's derivatives, as for the main walk
    # (a restart starts at rest: speed 0, no tangent).
    az, dz, tz, acc = _walk_path((*data, g_norm, zero, zero), wr, wr.lp.t_row, ctx.layout, ctx.max_alpha, P)
    tol_a = ctx.tol * (1.0 + jnp.abs(az))
    stop = live & ((wr.out == _STOP) | (wr.out == _UNBOUNDED))
    in_s = stop & (lo_r - tol_a <= az) & (az <= hi_r + tol_a)
    over = stop & (az > hi_r + tol_a)
    falls = live & (((wr.out == _C1) | (wr.out == _C2)) | (stop & ~in_s & ~over))
    timeout = live & (wr.out == _TIMEOUT)
    done = in_s | falls | timeout
    end = c_r + az[:, None] * v_r
    code = jnp.where(in_s, _REV_CAPTURABLE, jnp.where(falls, _REV_FALLS, jnp.where(timeout, _REV_TIMEOUT, out.code)))
    margin = jnp.where(in_s, -acc, jnp.where(falls & ~stop, -dz, jnp.where(falls, 0.0, out.margin)))
    moved = done | over
    out = _Reversal(
        code=code.astype(jnp.int32), margin=margin,
        com=jnp.where(moved[:, None], end, out.com),
        com_vel=jnp.where(done[:, None], dz[:, None] * v_r, out.com_vel),
        time=out.time + jnp.where(live, tz, 0.0),
        n_pivots=out.n_pivots + jnp.where(live, wr.n_pivots, 0),
        n_pieces=out.n_pieces + jnp.where(live, wr.n_pieces, 0))
    # Overshoot: stopped beyond the far side; reverse again from there.
    return (out, jnp.where(over[:, None], end, c_r), jnp.where(over[:, None], -v_r, v_r),
            jnp.where(over, az - hi_r, lo_r), jnp.where(over, az - lo_r, hi_r), over), None

  if n_rev == 0:
    return out
  (out, *_), _ = jax.lax.scan(restart, (out, origin, direction, lo, hi, alive), None, length=n_rev)
  return out


def _loop(body, carry, running, cap, args, ctx: _Ctx, name: str):
  """``_masked_while`` of ``body(carry, *args, ctx=...)`` (per state), or its kernel (``ctx.kernel``) named ``name``.

  With kernels the carry's LPs are narrow and padded from ``simplex.init`` on
  (``ctx.layout.width``: the lam columns padded to a power of two, one-hot
  reads), and so are its walk records (``_new_walk``), so that the kernel's
  padding and cropping are no-ops and no stage writes a full tableau.
  """
  if not ctx.kernel:
    return _masked_while(jax.vmap(functools.partial(body, ctx=ctx)), carry, running, cap, args, ctx.compact)
  # (masked_while masks the step itself where a block holds several states.)
  live, step = _masked_step(jax.vmap(functools.partial(body, ctx=ctx)), running, cap, masked=False)
  return _kernel_loop.masked_while(live, step, carry, args, block=ctx.kernel, num_warps=ctx.warps,
                                   name=f"capjax_{name}")


def _masked_step(body, running, cap, masked: bool = True):
  """``(live, step)`` of a masked per-state loop, for ``_masked_while`` and its kernel alike.

  ``live(carry)``: the states that go on (``running`` and under ``cap``
  iterations); ``step(carry, *args)``: one iteration of ``body`` (vmapped)
  that only those states take (``masked=False``: ``body`` itself, for
  ``_kernel_loop.masked_while``, which masks it where it needs to).
  """

  def live(c):
    return running(c) & (c.n_iter < cap)

  return live, (_kernel_loop.masked(live, body) if masked else body)


def _masked_while(body, carry, running, cap, args=(), compact=()):
  """``while_loop`` of a per-state ``body(carry, *args)`` (already vmapped) over states that run.

  A vmapped loop costs every lane every iteration until its slowest state is
  done, and a batch's iteration counts have a long tail (on random stances
  the most pivots are about 3x the mean). With ``compact`` (decreasing static
  sizes), once no more than ``compact[0]`` states still run, they are
  gathered (with their ``args``) into a batch of that size, the loop goes on
  there (and so on down the sizes), and the results are scattered back: the
  tail costs the few lanes that are in it. Every state takes the same steps
  either way; only which lanes compute them changes.
  """

  live, step = _masked_step(body, running, cap)

  def loop(c, until):
    return jax.lax.while_loop(lambda c: jnp.sum(live(c)) > until, lambda c: step(c, *args), c)

  B = running(carry).shape[0]
  sizes = [k for k in compact if k < B]
  if not sizes:
    return loop(carry, 0)
  c = loop(carry, sizes[0])
  # Padding slots copy the last state; they compute a lane's steps twice and are dropped.
  idx = jnp.nonzero(live(c), size=sizes[0], fill_value=B)[0]
  g = jnp.minimum(idx, B - 1)
  sub, sub_args = jax.tree_util.tree_map(lambda x: x[g], (c, args))
  sub = _masked_while(body, sub, running, cap, sub_args, sizes[1:])
  return jax.tree_util.tree_map(lambda x, y: x.at[idx].set(y, mode="drop"), c, sub)


def _run_walk(w: _Walk, g_norm, target, is_min: bool, ctx: _Ctx, cap, split: bool = False) -> _Walk:
  """A walk's loop; ``split``: its two-phase start first, in a loop of its own (XLA loops only).

  An XLA loop computes every part of the body for every lane (a kernel's
  branches skip the parts no state of its block needs), and the two-phase
  start is about 11 of the main walk's 16 iterations per state: a loop whose
  body holds only the primal pricing and pivot runs them for less. The same
  steps either way (``_walk_body``'s ``primal_only``); the rarer walks (C3.2,
  C3.3) keep one loop, one less to compile.
  """
  if split and not ctx.kernel:
    w = _loop(functools.partial(_walk_body, is_min=is_min, primal_only=True), w,
              lambda c: (c.out == _RUN) & (c.mode != DUAL), cap, (g_norm, target), ctx, "walk_start")
  w = _loop(functools.partial(_walk_body, is_min=is_min), w, lambda c: c.out == _RUN, cap, (g_norm, target), ctx,
            "walk_min" if is_min else "walk_max")
  return w._replace(out=jnp.where(w.out == _RUN, _TIMEOUT, w.out).astype(jnp.int32))


def _run_static(s: _Static, feas_only, ctx: _Ctx, cap) -> _Static:
  return _loop(_static_body, s, lambda c: ~c.done, cap, (feas_only,), ctx, "static")


def _repair_body(w: _Walk, ctx: _Ctx) -> _Walk:
  """Dual-simplex pivots until the basis is optimal at ``w.alpha`` (no integration)."""
  bland = w.degen >= ctx.bland_after
  dc = simplex.dual_choice(w.lp, ctx.layout, w.alpha, bland, ctx.tol, ctx.branch)
  out = jnp.where(dc.done, _STOP, jnp.where(dc.fail, _C2, _RUN)).astype(jnp.int32)
  return w._replace(lp=_apply(ctx, dc.found, w.lp, dc.r, dc.j, dc.found), out=out,
                    n_pivots=w.n_pivots + dc.found,
                    degen=jnp.where(dc.degenerate, w.degen + 1, 0), n_iter=w.n_iter + 1)


def _run_repair(w: _Walk, ctx: _Ctx, cap) -> _Walk:
  w = _loop(_repair_body, w, lambda c: c.out == _RUN, cap, (), ctx, "repair")
  return w._replace(out=jnp.where(w.out == _RUN, _TIMEOUT, w.out).astype(jnp.int32))


def _invalid(com, com_vel, contacts: Contacts, gravity):
  """Per-state INVALID_INPUT flag and the inputs with non-finite values zeroed."""
  fin = lambda x: jnp.all(jnp.isfinite(x), axis=-1)
  bad = ~(fin(com) & fin(com_vel))
  active = contacts.mask
  pts_ok = fin(contacts.points) & fin(contacts.normals) & jnp.isfinite(contacts.mu)
  nonzero = lambda x: jnp.sum(x * x, axis=-1) > 1e-18
  pts_ok = pts_ok & nonzero(contacts.normals)
  bad = bad | jnp.any(active & ~pts_ok, axis=-1) | jnp.any(active & (contacts.mu <= 0), axis=-1)
  # Per state: one state's bad gravity must not mark the whole batch invalid, and a zero
  # gravity (g_hat = 0 / 0) must be a status, not NaN pivots and a made-up label.
  g_ok = fin(gravity) & nonzero(gravity)
  bad = bad | ~jnp.any(active, axis=-1) | ~g_ok
  clean = lambda x: jnp.where(jnp.isfinite(x), x, 0.0)
  contacts = Contacts(points=clean(contacts.points), normals=clean(contacts.normals), mu=clean(contacts.mu),
                      mask=contacts.mask, tangents=None if contacts.tangents is None else clean(contacts.tangents))
  # A stand-in keeps the invalid states' arithmetic (and its derivatives) finite.
  gravity = jnp.where(g_ok[:, None], gravity, jnp.array([0.0, 0.0, -1.0], gravity.dtype))
  return bad, clean(com), clean(com_vel), contacts, gravity


@functools.partial(jax.jit, static_argnames=("config",))
def _capturability_flat(com, com_vel, contacts, gravity, mass, config):
  invalid, com, com_vel, contacts, gravity = _invalid(com, com_vel, contacts, gravity)
  # The verdict does not depend on the mass, but a non-positive one is a bug upstream.
  invalid = invalid | ~(jnp.isfinite(mass) & (mass > 0))
  mass = jnp.where(invalid, 1.0, mass)  # the flywheel's bound divides by it
  gravity = jnp.where(jnp.isfinite(gravity), gravity, jnp.array([0.0, 0.0, -9.81], gravity.dtype))
  n, chunk = com.shape[0], config.chunk(com.dtype, contacts.points.shape[-2])
  solve = functools.partial(_solve_batch, config=config, compact=config.compact_sizes(min(n, chunk), n))
  args = (com, com_vel, contacts, gravity, mass, invalid)
  return map_chunks(solve, args, chunk)


def _concrete(x) -> bool:
  return not isinstance(x, jax.core.Tracer)


def _check_values(contacts: Contacts, mass, gravity=None) -> None:
  """Errors for values that can only be a caller's mistake (where values are concrete).

  Non-finite numbers are not errors here: inside a pipeline they are data, and
  such states get ``Status.INVALID_INPUT``.
  """
  if mass is not None and _concrete(mass):
    m = np.asarray(mass)
    if np.any(np.isfinite(m) & (m <= 0)):
      raise ValueError(f"mass must be > 0, got min {m[np.isfinite(m)].min()}")
  if _concrete(contacts.mu) and _concrete(contacts.mask):
    mu = np.asarray(contacts.mu)
    active = np.broadcast_to(np.asarray(contacts.mask), mu.shape)
    if np.any(active & np.isfinite(mu) & (mu < 0)):
      raise ValueError(f"contacts.mu must be >= 0 (friction coefficients), got min {mu[active].min()}")
  if _concrete(contacts.normals) and _concrete(contacts.mask):
    n = np.linalg.norm(np.asarray(contacts.normals), axis=-1)
    active = np.broadcast_to(np.asarray(contacts.mask), n.shape)
    if np.any(active & np.isfinite(n) & (n < 1e-9)):
      raise ValueError("contacts.normals has zero-length normals on active contacts "
                       f"(first at index {tuple(int(i) for i in np.argwhere(active & (n < 1e-9))[0])}); "
                       "normals are normalized by capjax but must not vanish")
  if gravity is not None and _concrete(gravity) and np.shape(gravity)[-1:] == (3,):  # shapes: checked later
    g = np.linalg.norm(np.asarray(gravity, float), axis=-1)
    if np.any(np.isfinite(g) & (g < 1e-9)):
      raise ValueError("gravity must not vanish (the algorithm decelerates against it); got a zero vector"
                       + (f" at batch index {tuple(int(i) for i in np.argwhere(g < 1e-9)[0])}" if g.ndim else ""))


def _checked(com, com_vel, contacts: Optional[Contacts], mass, gravity, config: Config):
  """:func:`capturability`'s argument checks and casts, on shapes and dtypes (and concrete values).

  Returns ``((com, com_vel, contacts, gravity, mass), batch, dtype)``: the
  arguments of :func:`_capturability_batched`, the broadcast batch shape and
  the program's float dtype. Traces nothing, so :func:`capjax.label_sharded`
  gets the same errors and batch shape without tracing the engine.
  """
  if isinstance(com, CentroidalState):
    state = com
    com, com_vel, contacts, mass = state.com, state.com_vel, state.contacts, state.mass
  if com_vel is None or contacts is None:
    raise TypeError("capturability needs com, com_vel and contacts (or one CentroidalState)")
  if not (config.angular_momentum_rate_max >= 0 and np.isfinite(config.angular_momentum_rate_max)):
    raise ValueError(f"Config.angular_momentum_rate_max must be finite and >= 0, got "
                     f"{config.angular_momentum_rate_max}")
  if config.angular_momentum_rate_max > 0 and mass is None:
    raise ValueError("Config.angular_momentum_rate_max (a flywheel) needs the mass: the bound is in N m")
  if config.compact not in (None, 0) and not (isinstance(config.compact, int) and config.compact >= 2):
    raise ValueError(f"Config.compact must be None (auto), 0 (off) or a factor >= 2, got {config.compact!r}")
  if not (config.compact_levels is None or (type(config.compact_levels) is int and config.compact_levels in (1, 2))):
    raise ValueError(f"Config.compact_levels must be None (auto), 1 or 2, got {config.compact_levels!r}")
  k = config.kernel_block
  if k is not None and not (isinstance(k, int) and k >= 0 and k & (k - 1) == 0):
    raise ValueError(f"Config.kernel_block must be None (auto), 0 (off) or a power of two, got {k!r}")
  if not (isinstance(config.kernel_warps, int) and config.kernel_warps >= 1):
    raise ValueError(f"Config.kernel_warps must be an int >= 1, got {config.kernel_warps!r}")
  # Only metadata here (dtypes, shapes) and no eager jnp op, each of which is a
  # dispatch of its own (these checks and casts cost 450 us per call eagerly,
  # more than the engine at batch 1): jax arrays are cast inside the jitted
  # program, other inputs on the host (_array).
  for name, x in (("com", com), ("com_vel", com_vel), ("contacts.points", contacts.points),
                  ("contacts.normals", contacts.normals), ("contacts.mu", contacts.mu)):
    kind = _dtype(x)
    if jnp.issubdtype(kind, jnp.complexfloating) or kind == jnp.bool_:
      raise TypeError(f"{name} must be real numbers, got dtype {kind}")
  dt = _dtype(com)
  if not jnp.issubdtype(dt, jnp.floating):
    dt = jnp.dtype(jnp.result_type(float))
  _check_values(contacts, mass, gravity)
  for name, x in (("com", com), ("com_vel", com_vel), ("gravity", gravity)):
    if np.ndim(x) < 1 or np.shape(x)[-1] != 3:
      raise ValueError(f"{name} must have shape (..., 3), got {np.shape(x)}")
  for name in ("points", "normals"):
    x = getattr(contacts, name)
    if np.ndim(x) < 2 or np.shape(x)[-1] != 3:
      raise ValueError(f"contacts.{name} must have shape (..., K, 3), got {np.shape(x)}")
  points, normals, mu, mask = (np.shape(getattr(contacts, f)) for f in ("points", "normals", "mu", "mask"))
  k = points[-2]
  if k == 0:
    raise ValueError("contacts must hold at least one point slot (K >= 1); mask unused slots instead")
  if normals[-2] != k or mu[-1:] != (k,) or mask[-1:] != (k,):
    raise ValueError(f"contacts fields disagree on K: points {points}, normals {normals}, mu {mu}, mask {mask}")
  shapes = [np.shape(com)[:-1], np.shape(com_vel)[:-1], points[:-2], normals[:-2], mu[:-1], mask[:-1],
            np.shape(gravity)[:-1]]
  if mass is not None:
    shapes.append(np.shape(mass))
  try:
    batch = jnp.broadcast_shapes(*shapes)
  except ValueError as e:
    raise ValueError(f"batch shapes of com, com_vel, contacts, gravity and mass do not broadcast: {shapes}") from e
  contacts = Contacts(points=_array(contacts.points, dt), normals=_array(contacts.normals, dt),
                      mu=_array(contacts.mu, dt), mask=_array(contacts.mask, bool),
                      tangents=None if contacts.tangents is None else _array(contacts.tangents, dt))
  mass = np.ones((), dt) if mass is None else _array(mass, dt)
  return (_array(com, dt), _array(com_vel, dt), contacts, _array(gravity, dt), mass), tuple(batch), dt


def capturability(com, com_vel=None, contacts: Optional[Contacts] = None, mass=None, gravity=(0.0, 0.0, -9.81), *,
                  config: Config = Config()) -> Result:
  """Zero-step capturability of a batch of point-mass states (Del Prete et al. 2018).

  Args:
    com: ``(..., 3)`` CoM positions [m], or a :class:`CentroidalState` (then
      ``com_vel``, ``contacts`` and ``mass`` come from it).
    com_vel: ``(..., 3)`` CoM velocities [m/s].
    contacts: :class:`Contacts` with leading dims ``...`` (or broadcastable).
    mass: ``(...)`` total mass [kg]; the verdict does not depend on it, except
      with ``Config.angular_momentum_rate_max`` (then it is required).
    gravity: ``(3,)`` or ``(..., 3)`` gravity acceleration [m/s^2].
    config: static engine settings.

  Returns:
    A :class:`Result` with leading dims ``...``. Works under ``jax.jit`` and
    ``jax.vmap``, in float32 and float64.
  """
  args, batch, dt = _checked(com, com_vel, contacts, mass, gravity, config)
  return _capturability_batched(*args, batch=batch, config=config, dtype=dt)


def _dtype(x) -> np.dtype:
  # The dtype jnp.asarray(x) would have, without converting x.
  return jax.dtypes.canonicalize_dtype(x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype)


def _array(x, dtype):
  # jax arrays (and tracers) pass as they are, cast in the program; anything else becomes a NumPy array of
  # the program's dtype on the host, so the jit signature is the same whichever kind the caller passes.
  return x if isinstance(x, jax.Array) else np.asarray(x, dtype)


@functools.partial(jax.jit, static_argnames=("batch", "config", "dtype"))
def _capturability_batched(com, com_vel, contacts: Contacts, gravity, mass, batch, config, dtype):
  """Casts to ``dtype``, broadcasts to ``batch``, flattens, judges, and restores the leading dims (one jit)."""
  cast = lambda x: x.astype(dtype)
  com, com_vel, gravity = cast(com), cast(com_vel), cast(gravity)
  contacts = Contacts(points=cast(contacts.points), normals=cast(contacts.normals), mu=cast(contacts.mu),
                      mask=contacts.mask.astype(bool),
                      tangents=None if contacts.tangents is None else cast(contacts.tangents))
  mass = cast(mass)
  flat = math.prod(batch)
  k = contacts.points.shape[-2]
  bc = lambda x, tail: jnp.broadcast_to(x, batch + tail).reshape((flat,) + tail)
  c = Contacts(points=bc(contacts.points, (k, 3)), normals=bc(contacts.normals, (k, 3)), mu=bc(contacts.mu, (k,)),
               mask=bc(contacts.mask, (k,)),
               tangents=None if contacts.tangents is None else bc(contacts.tangents, (k, 3)))
  if flat == 0:
    # An empty batch: an empty result of the right shapes (the engine's reshapes need a state).
    one = lambda x: jnp.zeros((1,) + x.shape[1:], x.dtype)
    shapes = jax.eval_shape(lambda *a: _capturability_flat(*a, config), one(bc(com, (3,))), one(bc(com_vel, (3,))),
                            jax.tree_util.tree_map(one, c), one(bc(gravity, (3,))), one(bc(mass, ())))
    return jax.tree_util.tree_map(lambda x: jnp.zeros(batch + x.shape[1:], x.dtype), shapes)
  res = _capturability_flat(bc(com, (3,)), bc(com_vel, (3,)), c, bc(gravity, (3,)), bc(mass, ()), config)
  return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), res)
