"""The C3.3 restarts (stage 5): the paper's suggestion for a stop beyond the static interval.

Where the walk stops beyond the far end of the static interval (e.g. a CoM
hanging below its contacts), the paper's decision tree has no verdict (C3.3)
and suggests walking again with the velocity reversed. That is what this stage
does, at most ``Config.max_reversals`` times, on compact sub-batches of the
states that need it (:func:`capjax._loop.on_few`).
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import jax
import jax.numpy as jnp

from capjax import _loop, replay
from capjax._stage import Ctx, batched_init
from capjax.walk import End, new_walk, run_walk, walk_lp_data


class Settle(enum.IntEnum):
  """How the restarts of one state ended (``Reversal.code``)."""

  NONE = 0  # not in C3.3
  CAPTURABLE = 1  # a restart stopped inside the static interval
  FALLS = 2  # a restart ended in C1 or C2, or stopped short of the interval
  UNRESOLVED = 3  # every restart overshot: still C3.3
  TIMEOUT = 4  # a restart reached Config.max_iterations


class Reversal(NamedTuple):
  """Outcome of the C3.3 restarts, per state (``code`` is a :class:`Settle`)."""

  code: jax.Array
  margin: jax.Array
  com: jax.Array  # (B, 3) where the last walk ended [m]
  com_vel: jax.Array  # (B, 3) its velocity there [m/s]
  time: jax.Array
  n_pivots: jax.Array
  n_pieces: jax.Array


def _reversals(contacts, origin, direction, lo, hi, time, alive, g_hat, g_norm, flywheel, ctx: Ctx, cap, P,
               n_rev) -> Reversal:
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
  code = jnp.where(alive, Settle.UNRESOLVED, Settle.NONE).astype(jnp.int32)
  out = Reversal(code=code, margin=zero, com=origin, com_vel=jnp.zeros_like(origin), time=time, n_pivots=i0,
                  n_pieces=i0)
  init = batched_init(ctx.layout)
  sg = jax.lax.stop_gradient

  def restart(carry, _):
    # A scan, not a Python loop: the restart's walk and replay are compiled
    # once, whatever max_reversals is (each unrolled copy would be compiled
    # on its own; docs/optimization_log.md, item 6).
    out, c_r, v_r, lo_r, hi_r, live = carry
    data = walk_lp_data(contacts, c_r, v_r, g_hat, flywheel)

    start = lambda: init(*(sg(x) for x in data), 0.0, 1.0, ctx.tol)

    def walk(_):
      return run_walk(new_walk(start(), zero, live, ctx), sg(g_norm), zero + ctx.max_alpha, True, ctx, cap)

    def skip(_):
      lp = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), jax.eval_shape(start))
      return new_walk(lp, zero, jnp.zeros(B, bool), ctx)

    wr = jax.lax.cond(jnp.any(live), walk, skip, None)
    # The loop's values with the replay's derivatives, as for the main walk
    # (a restart starts at rest: speed 0, no tangent).
    az, dz, tz, acc = replay.walk_path((*data, g_norm, zero, zero), wr, wr.lp.t_row, ctx.layout, ctx.max_alpha, P)
    tol_a = ctx.tol * (1.0 + jnp.abs(az))
    stop = live & ((wr.out == End.STOP) | (wr.out == End.UNBOUNDED))
    in_s = stop & (lo_r - tol_a <= az) & (az <= hi_r + tol_a)
    over = stop & (az > hi_r + tol_a)
    falls = live & (((wr.out == End.C1) | (wr.out == End.C2)) | (stop & ~in_s & ~over))
    timeout = live & (wr.out == End.TIMEOUT)
    done = in_s | falls | timeout
    end = c_r + az[:, None] * v_r
    code = jnp.where(in_s, Settle.CAPTURABLE,
                     jnp.where(falls, Settle.FALLS, jnp.where(timeout, Settle.TIMEOUT, out.code)))
    margin = jnp.where(in_s, -acc, jnp.where(falls & ~stop, -dz, jnp.where(falls, 0.0, out.margin)))
    moved = done | over
    out = Reversal(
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


def restarts(c33, contacts, com, v, alpha, alpha_zv, s_min, s_max, time, g_hat, g_norm, flywheel, ctx: Ctx, cap,
             P, n_rev) -> Reversal:
  """Stage 5 for the states ``c33`` (``(B,)``): the walk stopped beyond the static interval ``[s_min, s_max]``.

  Args:
    com, v: ``(B, 3)`` the initial CoM and direction of motion.
    alpha: ``(B,)`` the stop along ``v``, with the main walk's replayed
      derivatives (the restarts start there, so their derivatives chain
      through it); ``alpha_zv``: the loop's value of it.
    s_min, s_max, time: ``(B,)`` the static interval and the time at the stop.
    g_hat, g_norm, flywheel: as for the main walk (``flywheel`` ``(B,)`` or None).
    P, n_rev: ``Config.max_pieces``, ``Config.max_reversals``.

  Returns:
    A :class:`Reversal` per state (``Settle.NONE`` outside ``c33``).
  """
  B = c33.shape[0]
  zero = jnp.zeros(B, com.dtype)
  i0 = jnp.zeros(B, jnp.int32)
  rev_in = (contacts, com + alpha[:, None] * v, -v, alpha_zv - s_max, alpha_zv - s_min, time, g_hat, g_norm,
            flywheel)
  rev_fn = lambda x, alive: _reversals(*x[:6], alive, *x[6:], ctx, cap, P, n_rev)
  return _loop.on_few(c33, rev_fn, rev_in, Reversal(code=i0, margin=zero, com=jnp.zeros_like(com),
                                                    com_vel=jnp.zeros_like(com), time=zero, n_pivots=i0,
                                                    n_pieces=i0))
