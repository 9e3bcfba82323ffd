"""The derivatives: the discrete path the loops took, replayed differentiably (a ``custom_jvp``).

The loops decide a discrete path: the optimal basis of every linear piece a
walk integrated and how each piece ended (:class:`capjax.walk.PieceEnd`), the
basis where the static LP read ``s_min``, the basis stage 4 repaired. Their
values carry no derivatives (pivot choices are piecewise constant). Here each
piece's ``beta``, ``gamma`` (eq. 28) and breakpoint (eq. 29) are solved again
from the original data on the recorded basis, and the pieces integrated again
in closed form (:mod:`capjax.integrate`), so derivatives flow through the
final optimal bases and the integration, never through pivot choices.

:func:`loop_values` attaches them: its values are the loops' (bitwise), its
tangents those of the replay, which runs only when a derivative is asked for.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from capjax import integrate, simplex
from capjax.walk import PieceEnd, Walk


def _replay_walk(W, a, b0, b1, g_norm, speed, target, w: Walk, t_row, layout: simplex.Layout, max_alpha, is_min):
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
    end = jnp.where(kind == PieceEnd.BREAK, end_break, jnp.where(kind == PieceEnd.C1, end_c1, max_alpha))
    p = integrate.piece(dalpha, a0, gamma, jnp.maximum(end - alpha, 0.0))
    new = (alpha + p.du, p.dalpha, time + p.dt, a0 + gamma * p.du)
    active = (k < w.n_pieces) & ok
    return jax.tree_util.tree_map(lambda n, o: jnp.where(active, n, o), new, carry), None

  z = jnp.zeros((), dt)
  (alpha, dalpha, time, acc), _ = jax.lax.scan(one, (z, speed, z, z), jnp.arange(w.bases.shape[0]))
  return alpha, dalpha, time, acc




def walk_path(data, w: Walk, t_row, layout: simplex.Layout, max_alpha, pieces: int, is_min=True):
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
  return loop_values(replay, (w.alpha, w.dalpha, w.time, w.acc), data, (w, t_row))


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


def c32_path(data, aux):
  return jax.vmap(_s_min_and_margin_32)(*data, *aux)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def loop_values(fn, values, data, aux):
  """``values`` (computed by the loops) with the derivatives of ``fn(data, aux)``, its differentiable recomputation.

  ``aux`` holds the discrete path (bases, rows); only ``data`` carries tangents.
  """
  del fn, data, aux
  return jax.tree_util.tree_map(jax.lax.stop_gradient, values)


@loop_values.defjvp
def _loop_values_jvp(fn, primals, tangents):
  values, data, aux = primals
  out = loop_values(fn, values, data, aux)
  _, tan = jax.jvp(lambda d: fn(d, aux), (data,), (tangents[1],))
  return out, tan
