"""The walk along alpha: Algorithms 1 and 2 of the paper, and the repair of stage 4.

A walk follows the CoM along its line of motion ``c(alpha) = c0 + alpha v``
while the parametric LP (25) gives the least (Algorithm 1: ``ddalpha_min``) or
the largest (Algorithm 2: ``ddalpha_max``) acceleration along ``v``. At
``alpha = 0`` a two-phase simplex finds an optimal basis; on that basis
``ddalpha`` is linear in ``alpha`` (``beta + gamma alpha``, eq. 28) up to the
breakpoint where a basic variable reaches 0 (eq. 29), and the piece is
integrated in closed form (:mod:`capjax.integrate`); a dual-simplex pivot then
repairs the basis (warm start), and the walk goes on. Algorithm 1 ends in C1
(the deceleration is gone for good), C2 (no feasible acceleration) or a stop
at ``alpha_zv`` (C3); Algorithm 2 (C3.2) in reaching ``s_min`` or stopping
short of it. An unbounded LP at the start means the CoM stops at once.

Each iteration of :func:`walk_body` is one pivot or one event (one piece) of
one state; :func:`run_walk` is its loop over a chunk. The walk records the
basis of each piece and how it ended, so that :mod:`capjax.replay` can
recompute the end differentiably.

All LPs are built in units where ``|g| = 1`` and with moments about the initial
CoM (:func:`walk_lp_data`), so every tableau entry is O(1).
"""

from __future__ import annotations

import enum
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from capjax import _loop, cones, integrate, simplex
from capjax._stage import Ctx, Mode, apply, batched_init, run, when
from capjax.types import Contacts


class End(enum.IntEnum):
  """How a walk ended (``Walk.out``)."""

  RUN = 0  # still running
  C1 = 1  # Algorithm 1's C1 (Algorithm 2: s_min reached while moving)
  C2 = 2  # no feasible acceleration (LP infeasible)
  STOP = 3  # the CoM stopped (Walk.acc holds ddalpha there)
  UNBOUNDED = 4  # the LP is unbounded: the CoM stops at once
  TIMEOUT = 5  # Config.max_iterations or Config.max_pieces reached


class PieceEnd(enum.IntEnum):
  """How an integrated piece ended (``Walk.kinds``): what its end moves with under a derivative."""

  BREAK = 0  # a breakpoint (eq. 29): a basic variable reached 0
  STOP = 1  # the CoM stopped inside it
  C1 = 2  # ddalpha_min reached 0 (Algorithm 2: alpha reached s_min)
  OTHER = 3  # max_alpha (an unbounded piece)


class Walk(NamedTuple):
  """Per-state carry of a walk along alpha (Algorithms 1 and 2)."""

  lp: simplex.LP
  mode: jax.Array  # Mode.PRIMAL1, Mode.PRIMAL2 or Mode.DUAL
  alpha: jax.Array  # position along v, also the LP parameter theta [m]
  dalpha: jax.Array  # speed along v [m/s]
  time: jax.Array  # elapsed time [s]
  acc: jax.Array  # ddalpha at the stop [m/s^2] (set with End.STOP)
  degen: jax.Array  # consecutive degenerate pivots
  out: jax.Array  # outcome, End.RUN while running
  n_pivots: jax.Array
  n_pieces: jax.Array
  n_iter: jax.Array
  # The walk's discrete path, replayed differentiably (see capjax.replay):
  bases: jax.Array  # (P, m) int32 basis of each integrated piece (m = 6, or 7 with a flywheel)
  blocks: jax.Array  # (P,) int32 row whose basic value ends the piece
  kinds: jax.Array  # (P,) int32 how the piece ended: PieceEnd


class _Event(NamedTuple):
  """The integration of a walk's current piece (one state): what ``walk_body`` does at an event."""

  beta_n: jax.Array  # t* = beta_n + gamma_n alpha on the basis, in units of |g|
  gamma_n: jax.Array
  a0: jax.Array  # ddalpha at the start of the piece [m/s^2]
  gamma: jax.Array  # its slope [1/s^2]
  end: jax.Array  # where the basis stops being feasible
  block: jax.Array  # the row that blocks there
  piece: integrate.Piece  # the piece integrated up to end (or C1's alpha_star, or target)
  c1_now: jax.Array  # Algorithm 1's C1 holds at the start of the piece (always False for Algorithm 2)
  c1_end: jax.Array  # C1 (Algorithm 2: s_min reached) at the end of the piece
  out: jax.Array  # the walk's outcome if the piece is the last: End.STOP, End.C1, or End.RUN
  kind: jax.Array  # how the piece ended: a PieceEnd


def _event(lp, alpha, dalpha, g_norm, target, is_min: bool, ctx: Ctx) -> _Event:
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
  out = jnp.where(p.stopped, End.STOP, jnp.where(at_end, End.C1, End.RUN))
  if is_min:
    out = jnp.where(c1_now, End.C1, out)
  kind = jnp.where(p.stopped, PieceEnd.STOP,
                   jnp.where(c1_end, PieceEnd.C1, jnp.where(at_end, PieceEnd.OTHER, PieceEnd.BREAK)))
  i32 = lambda x: jnp.asarray(x, jnp.int32)
  return _Event(beta_n=beta_n, gamma_n=gamma_n, a0=a0, gamma=gamma, end=end, block=i32(block), piece=p,
                c1_now=c1_now, c1_end=c1_end, out=i32(out), kind=i32(kind))


def _record_piece(bases, blocks, kinds, basis, n_pieces, move, step, c1_now, block, kind, *, is_min: bool,
                  pieces: int):
  """The walk's piece records after one iteration: slot ``n_pieces`` gets the basis, block and kind of a piece.

  ``bases`` (P, m), ``blocks`` (P,), ``kinds`` (P,) hold the pieces integrated so far (``pieces`` or P slots;
  the last slot is overwritten once they are full); ``move`` says a piece was integrated, ``step`` that an
  event was evaluated, ``c1_now`` that it ended the walk at the piece's start.
  """
  P = pieces or bases.shape[0]
  slot = (jnp.arange(bases.shape[0]) == jnp.minimum(n_pieces, P - 1)) & move
  kinds = jnp.where(slot, kind, kinds)
  if is_min:
    # C1 at the start of a piece: the last piece's breakpoint is where
    # ddalpha_min reached 0. That coincidence is common (the pyramid's
    # generator weights at a corner cancel as the horizontal force does), and
    # there the end moves like the zero of ddalpha_min, not like the
    # breakpoint: with the data perturbed either way the walk still ends where
    # ddalpha_min = 0. The replay follows that zero.
    last = (jnp.arange(bases.shape[0]) == n_pieces - 1) & step & c1_now & (kinds == PieceEnd.BREAK)
    kinds = jnp.where(last, PieceEnd.C1, kinds)
  return (jnp.where(slot[:, None], basis[None, :], bases), jnp.where(slot, block, blocks), kinds)


def walk_body(w: Walk, g_norm, target, is_min: bool, ctx: Ctx, primal_only: bool = False) -> Walk:
  """One pivot or one event of a walk; ``target`` caps alpha (``s_min`` for Algorithm 2).

  Each part (primal pricing, dual pricing, the event, the pivot, the records)
  is computed only where the state needs it (:func:`capjax._stage.when`);
  that changes what a kernel computes, not its results.

  ``primal_only``: the walk's two-phase start alone (its primal pivots at
  ``alpha = 0``; no dual pricing, event or record). A state whose phase 2 is
  optimal turns Mode.DUAL without a step and without counting an iteration, so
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
  p1 = (w.mode == Mode.PRIMAL1) & (simplex.phase1_infeasibility(lp, lay, w.alpha) > 10 * tol)
  pc = when(ctx, w.mode != Mode.DUAL,
            lambda lp, p1, alpha, bland: simplex.primal_choice(lp, lay, p1, alpha, bland, tol),
             None, lp, p1, w.alpha, bland)
  infeasible = p1 & (pc.done | pc.fail)
  in_p2 = ~p1 & (w.mode != Mode.DUAL)
  unbounded = in_p2 & pc.fail
  use_p = (p1 | in_p2) & pc.found
  if primal_only:
    handoff = in_p2 & pc.done
    ended = jnp.where(~use_p & unbounded, End.UNBOUNDED, jnp.where(~use_p & infeasible, End.C2, w.out))
    return w._replace(
        lp=apply(ctx, use_p, lp, pc.r, pc.j, use_p),
        mode=i32(jnp.where(use_p, jnp.where(p1, Mode.PRIMAL1, Mode.PRIMAL2), jnp.where(handoff, Mode.DUAL, w.mode))),
        degen=jnp.where(use_p, jnp.where(pc.degenerate, w.degen + 1, 0), w.degen),
        out=i32(ended),
        n_pivots=w.n_pivots + use_p.astype(jnp.int32),
        n_iter=w.n_iter + (~handoff).astype(jnp.int32))
  in_dual = (w.mode == Mode.DUAL) | (in_p2 & pc.done)
  dc = when(ctx, in_dual, lambda lp, alpha, bland: simplex.dual_choice(lp, lay, alpha, bland, tol, ctx.branch),
             None, lp, w.alpha, bland)
  infeasible = infeasible | (in_dual & dc.fail)
  ready = in_dual & dc.done

  used = in_dual & dc.found
  r = jnp.where(use_p, pc.r, dc.r)
  j = jnp.where(use_p, pc.j, dc.j)
  do = use_p | used
  degenerate = jnp.where(use_p, pc.degenerate, dc.degenerate)
  mode = jnp.where(use_p & p1, Mode.PRIMAL1, jnp.where(use_p, Mode.PRIMAL2, Mode.DUAL))

  # The event (no pivot, a primal feasible basis): integrate the current piece.
  step = ready & ~do
  ev = when(ctx, step, functools.partial(_event, is_min=is_min, ctx=ctx), None, lp, w.alpha, w.dalpha, g_norm,
             target)
  p = ev.piece
  move = step & ~ev.c1_now if is_min else step  # a piece is integrated (and recorded)
  end_now = ~do & (unbounded | infeasible)
  ended = jnp.where(end_now, jnp.where(unbounded, End.UNBOUNDED, End.C2), jnp.where(step, ev.out, w.out))
  out = jnp.where(do, w.out, ended)

  bases, blocks, kinds = when(ctx, step, functools.partial(_record_piece, is_min=is_min, pieces=ctx.pieces),
                               lambda *a: a[:3], w.bases, w.blocks, w.kinds, lp.basis,
                               w.n_pieces, move, step, ev.c1_now, ev.block, ev.kind)
  # The pivot (a no-op where not do); a full tableau's waits for the event's reads (simplex.pivot's after).
  lp = apply(ctx, do, lp, r, j, do, after=(ev.beta_n, ev.gamma_n, ev.end))
  return w._replace(
      lp=lp,
      mode=i32(jnp.where(do, mode, jnp.where(step, Mode.DUAL, w.mode))),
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


def new_walk(lp, speed, running, ctx: Ctx) -> Walk:
  """A walk's carry at ``alpha = 0``; with kernels its ``ctx.pieces`` records are padded to a power of two."""
  z = jnp.zeros_like(speed)
  i0 = jnp.zeros(speed.shape, jnp.int32)
  slots = _loop.pow2(ctx.pieces) if ctx.kernel else ctx.pieces
  rec = jnp.zeros(speed.shape + (slots,), jnp.int32)
  return Walk(lp=lp, mode=i0 + Mode.PRIMAL1, alpha=z, dalpha=speed, time=z, acc=z, degen=i0,
              out=jnp.where(running, End.RUN, End.C1).astype(jnp.int32), n_pivots=i0, n_pieces=i0, n_iter=i0,
              bases=jnp.zeros(speed.shape + (slots, lp.basis.shape[-1]), jnp.int32), blocks=rec, kinds=rec)


def run_walk(w: Walk, g_norm, target, is_min: bool, ctx: Ctx, cap, split: bool = False) -> Walk:
  """A walk's loop; ``split``: its two-phase start first, in a loop of its own (XLA loops only).

  An XLA loop computes every part of the body for every lane (a kernel's
  branches skip the parts no state of its block needs), and the two-phase
  start is about 11 of the main walk's 16 iterations per state: a loop whose
  body holds only the primal pricing and pivot runs them for less. The same
  steps either way (``walk_body``'s ``primal_only``); the rarer walks (C3.2,
  C3.3) keep one loop, one less to compile.
  """
  if split and not ctx.kernel:
    w = run(functools.partial(walk_body, is_min=is_min, primal_only=True), w,
            lambda c: (c.out == End.RUN) & (c.mode != Mode.DUAL), cap, (g_norm, target), ctx, "walk_start")
  w = run(functools.partial(walk_body, is_min=is_min), w, lambda c: c.out == End.RUN, cap, (g_norm, target), ctx,
          "walk_min" if is_min else "walk_max")
  return w._replace(out=jnp.where(w.out == End.RUN, End.TIMEOUT, w.out).astype(jnp.int32))


def _repair_body(w: Walk, ctx: Ctx) -> Walk:
  """Dual-simplex pivots until the basis is optimal at ``w.alpha`` (no integration)."""
  bland = w.degen >= ctx.bland_after
  dc = simplex.dual_choice(w.lp, ctx.layout, w.alpha, bland, ctx.tol, ctx.branch)
  out = jnp.where(dc.done, End.STOP, jnp.where(dc.fail, End.C2, End.RUN)).astype(jnp.int32)
  return w._replace(lp=apply(ctx, dc.found, w.lp, dc.r, dc.j, dc.found), out=out,
                    n_pivots=w.n_pivots + dc.found,
                    degen=jnp.where(dc.degenerate, w.degen + 1, 0), n_iter=w.n_iter + 1)


def run_repair(w: Walk, ctx: Ctx, cap) -> Walk:
  w = run(_repair_body, w, lambda c: c.out == End.RUN, cap, (), ctx, "repair")
  return w._replace(out=jnp.where(w.out == End.RUN, End.TIMEOUT, w.out).astype(jnp.int32))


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


def without_flywheel(W, K: int):
  """``W`` of :func:`walk_lp_data` with the flywheel's rates set to 0 (its columns then only fill the 7th row)."""
  return W.at[..., 3:6, 4 * K:].set(0.0) if W.shape[-2] > simplex.N_ROWS else W


def main_walk(lp, speed, running, g_norm, ctx: Ctx, cap) -> Walk:
  """Stage 1, Algorithm 1 for the states ``running`` (``(B,)``), from their LPs at ``alpha = 0``.

  ``speed``, ``g_norm``: ``(B,)`` [m/s], [m/s^2]. More than ``ctx.pieces``
  pieces is a timeout too (their bases are the replay's records).
  """
  zero = jnp.zeros_like(speed)
  w = run_walk(new_walk(lp, speed, running, ctx), g_norm, zero + ctx.max_alpha, True, ctx, cap, split=True)
  return w._replace(out=jnp.where(w.n_pieces > ctx.pieces, End.TIMEOUT, w.out).astype(jnp.int32))


def walk_back(data, speed, c32, s_min, g_norm, lp_walk, ctx: Ctx, cap) -> Walk:
  """Stage 3, Algorithm 2 (``ddalpha_max``) from ``alpha = 0`` towards ``s_min`` for the C3.2 states ``c32``.

  ``data``: :func:`walk_lp_data`'s ``(W, a, b0, b1)`` (batched, no tangents);
  ``lp_walk``: stage 1's LPs, the shapes of the skipped stage's carry. Ends in
  ``End.C1`` (or ``End.UNBOUNDED``) where it reached ``s_min`` moving, in
  ``End.STOP`` where it stopped short of it.
  """
  def stage(_):
    lp = batched_init(ctx.layout)(*data, 0.0, -1.0, ctx.tol)
    return run_walk(new_walk(lp, speed, c32, ctx), g_norm, s_min, False, ctx, cap)

  return jax.lax.cond(jnp.any(c32), stage, lambda _: new_walk(lp_walk, speed, jnp.zeros(c32.shape, bool), ctx), None)


def margin_at(w: Walk, s_min, reached, g_norm, max_margin, ctx: Ctx, cap):
  """Stage 4 for C3.2.1 (``reached``): ``(repaired walk, -ddalpha_min(s_min))`` from stage 1's tableau ``w``.

  Dual pivots repair ``w``'s final basis to ``alpha = s_min`` (``(B,)``); the
  margin is ``max_margin`` where the LP there is unbounded.
  """
  B = reached.shape[0]
  # The repair neither reads nor writes the walk's records: one slot each, not
  # carried through its loop (a kernel would load and store them all).
  w1 = w._replace(bases=w.bases[:, :1], blocks=w.blocks[:, :1], kinds=w.kinds[:, :1])

  def stage(_):
    m = w1._replace(mode=jnp.full(B, Mode.DUAL, jnp.int32), alpha=s_min, out=jnp.where(reached, End.RUN, End.C1),
                    n_iter=jnp.zeros(B, jnp.int32))
    return run_repair(m, ctx, cap)

  wm = jax.lax.cond(jnp.any(reached), stage, lambda _: w1, None)
  beta_m, gamma_m = jax.vmap(simplex.t_value, in_axes=(0, None))(wm.lp, ctx.layout)
  return wm, jnp.where(wm.out == End.UNBOUNDED, max_margin, -g_norm * (beta_m + gamma_m * s_min))
