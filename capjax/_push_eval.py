"""The engine along a push direction, on flat batches: what the push searches evaluate.

:func:`_flatten` broadcasts a :class:`capjax.CentroidalState` ``(..., 3)`` and
extra per-state arrays to one batch and flattens it to ``(B,)`` (leading dim
first); :func:`_unflatten` restores the leading dims ``...``. :func:`_evaluate`
runs :func:`capjax.capturability` at CoM velocities ``v`` ``(B, 3)`` and
returns an :class:`_Eval` ``(B,)``: capturable, margin and status, with the
margin's derivative along the push ``d`` (one ``jax.jvp``) or the full
``d margin / d com_vel`` ``(B, 3)`` (three forward tangents), non-finite
derivatives set to zero.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from capjax.capturability import capturability
from capjax.types import CentroidalState, Config, Contacts


def _flatten(state: CentroidalState, *extra):
  """Broadcasts ``state`` and ``extra`` arrays ``(..., 3)`` / ``(...)`` to one batch; flattens it.

  Returns ``(batch_shape, flat_state, flat_extras)``; ``extra`` entries may be
  ``None`` (kept) or have trailing dims given as ``(array, n_trailing)``.
  """
  shapes = [jnp.shape(state.com)[:-1], jnp.shape(state.com_vel)[:-1], jnp.shape(state.mass),
            jnp.shape(state.contacts.points)[:-2]]
  for x, nt in extra:
    if x is not None:
      shapes.append(jnp.shape(x)[:len(jnp.shape(x)) - nt])
  batch = tuple(jnp.broadcast_shapes(*shapes))
  n = math.prod(batch)

  def bc(x, nt):
    x = jnp.asarray(x)
    tail = x.shape[x.ndim - nt:] if nt else ()
    return jnp.broadcast_to(x, batch + tail).reshape((n,) + tail)

  c = state.contacts
  contacts = Contacts(points=bc(c.points, 2), normals=bc(c.normals, 2), mu=bc(c.mu, 1), mask=bc(c.mask, 1),
                      tangents=None if c.tangents is None else bc(c.tangents, 2))
  flat = CentroidalState(com=bc(state.com, 1), com_vel=bc(state.com_vel, 1), mass=bc(state.mass, 0),
                         contacts=contacts)
  return batch, flat, [None if x is None else bc(x, nt) for x, nt in extra]


def _unflatten(batch, tree):
  return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]) if x.ndim else x, tree)


class _Eval(NamedTuple):
  """One evaluation of the margin along the push, per state ``(B,)``."""

  capturable: jax.Array
  margin: jax.Array
  status: jax.Array
  dds: jax.Array  # d margin / d s [1/s or -], 0 without derivatives
  grad: jax.Array  # (B, 3) d margin / d com_vel, 0 unless with_grad


def _evaluate(state: CentroidalState, v, d, gravity, config: Config, mode: str) -> _Eval:
  """The engine at CoM velocities ``v`` ``(B, 3)``; derivatives along ``d`` per ``mode``.

  ``mode``: ``"value"`` (no derivative), ``"jvp"`` (``d margin/d s`` along
  ``d``) or ``"grad"`` (the full ``d margin / d com_vel`` by three forward
  tangents, and its projection on ``d``).
  """
  f = lambda vv: capturability(state.com, vv, state.contacts, state.mass, gravity, config=config)
  zeros3 = jnp.zeros_like(v)
  if mode == "value":
    r = f(v)
    return _Eval(r.capturable, r.margin, r.status, jnp.zeros_like(r.margin), zeros3)
  if mode == "jvp":
    r, t = jax.jvp(f, (v,), (d,))
    dds = t.margin
    grad = zeros3
  else:
    r = f(v)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=v.dtype)[:, None, :], (3,) + v.shape)
    # Three forward tangents: the loops (on stop_gradient data) run once per tangent
    # batch; the replay is what the tangents pay for.
    cols = jax.vmap(lambda t: jax.jvp(lambda vv: f(vv).margin, (v,), (t,))[1])(eye)  # (3, B)
    grad = jnp.moveaxis(cols, 0, -1)
    dds = jnp.sum(grad * d, -1)
  clean = lambda x: jnp.where(jnp.isfinite(x), x, 0.0)
  return _Eval(r.capturable, r.margin, r.status, clean(dds), clean(grad))
