"""What the engine's stages share: the simplex modes, the static context of a per-state body, its loop.

Each stage (:mod:`capjax.walk`, :mod:`capjax.static`, :mod:`capjax.reversal`)
writes a per-state body ``body(carry, *args, ctx) -> carry`` that does one
simplex pivot or one event of the algorithm, and runs it with :func:`run`
over the states of a chunk (:func:`capjax._loop.masked_while`).
"""

from __future__ import annotations

import enum
import functools
from typing import NamedTuple

import jax

from capjax import _loop, simplex


class Mode(enum.IntEnum):
  """Which simplex a state's tableau is in."""

  PRIMAL1 = 0  # phase 1: driving the artificials out
  PRIMAL2 = 1  # phase 2: optimizing at alpha = 0
  DUAL = 2  # optimal; dual pivots repair it as alpha moves


class Ctx(NamedTuple):
  """Static numbers shared by the per-state bodies.

  ``layout`` is narrow (``layout.width > 0``) where the loops are kernels.
  """

  layout: simplex.Layout
  tol: float  # feasibility tolerance, in units of |g|
  max_alpha: float  # Config.max_alpha [m]
  bland_after: int  # Config.bland_after
  compact: tuple = ()  # sub-batch sizes of the loops' tails (capjax._loop.masked_while)
  pieces: int = 0  # Config.max_pieces (the walk's records may be padded beyond it)
  kernel: int = 0  # states per loop kernel instance (0: XLA loops)
  warps: int = 1  # Triton warps per kernel instance

  @property
  def branch(self):
    """:func:`when` for this context, as a ``branch(pred, fn, default, *ops)`` for ``simplex``'s choices."""
    return functools.partial(when, self)


def when(ctx: Ctx, pred, fn, default, *ops):
  """``fn(*ops)``, needed only where ``pred`` holds: a kernel's block skips it when no state needs it.

  (:func:`capjax._loop.when`.) An XLA loop steps a whole chunk, in which some
  state nearly always needs each part: there it runs ``fn`` unconditionally.
  """
  return _loop.when(pred, fn, default, *ops) if ctx.kernel else fn(*ops)


def apply(ctx: Ctx, pred, lp, r, j, do, row_scale=None, after=()):
  """``simplex.apply`` (a pivot where ``do``, rows rescaled by ``row_scale``), run only where ``pred`` needs it.

  ``after`` (what a full tableau's pivot waits for, ``simplex.pivot``) is
  dropped for the kernels' narrow LPs, whose pivot reads none.
  """
  after = () if ctx.layout.padded else after
  fn = lambda lp, r, j, do, row_scale, after: simplex.apply(lp, r, j, do, row_scale, after=after, layout=ctx.layout)
  return when(ctx, pred, fn, lambda lp, *_: lp, lp, r, j, do, row_scale, after)


def run(body, carry, running, cap, args, ctx: Ctx, name: str):
  """The loop of a per-state ``body(carry, *args, ctx=...)`` over the states where ``running(carry)`` holds.

  At most ``cap`` iterations per state (the carry's ``n_iter``). With kernels
  (``ctx.kernel``) the carry's LPs are narrow and padded from ``simplex.init``
  on (``ctx.layout.width``: the lam columns padded to a power of two, one-hot
  reads), and so are the walk's records, so that the kernel's padding and
  cropping are no-ops and no stage writes a full tableau. ``name``: the
  kernel's, ``capjax_<name>``.
  """
  live = lambda c: running(c) & (c.n_iter < cap)
  return _loop.masked_while(live, jax.vmap(functools.partial(body, ctx=ctx)), carry, args, block=ctx.kernel,
                            compact=ctx.compact, num_warps=ctx.warps, name=f"capjax_{name}")


def batched_init(layout: simplex.Layout):
  """``simplex.init`` over a batch of LPs (shared ``theta0``, ``sigma``, ``tol``), narrow where ``layout`` is."""
  return jax.vmap(functools.partial(simplex.init, width=layout.width), in_axes=(0, 0, 0, 0, None, None, None))
