"""The worst push: the smallest CoM-velocity change, over all directions, that makes a state not capturable.

:func:`worst_push` minimizes :func:`capjax.studies.max_push`'s answer
``s*(d)`` over unit directions ``d`` (the whole sphere, or horizontal ones)
with multi-start optax Adam, batched and under ``jit``; it returns a
:class:`WorstPushResult` (leading dims ``...``, ``K`` starts).
:func:`push_sensitivity` is the gradient it follows: ``d s* / d direction``
``(..., 3)`` from the implicit function theorem at the final bracket of a
:class:`PushResult`. :func:`fibonacci_sphere` and :func:`circle_directions`
give the starts' directions ``(n, 3)``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from capjax._push_eval import _flatten, _unflatten
from capjax._push_search import PushResult, PushStatus, _search
from capjax.types import GRAVITY, CentroidalState, Config, Status

_GRAVITY = GRAVITY  # the default of every study


def push_sensitivity(result: PushResult, direction):
  """The derivative of :func:`max_push`'s answer with respect to the push direction (implicit function theorem).

  At the label change ``f(v + s* d) = 0`` (``g = f |f|`` is smooth on each
  side of it), a tangent change ``delta`` of the unit direction moves the
  crossing by ``ds* = -s* grad f . delta / (grad f . d)``: the ratio is the
  same for ``f`` and ``g``, so either end of the final bracket gives it. The
  ``hi`` end is used when its status is C1 or C2 (exact derivatives, and a
  margin that vanishes at the crossing on both kinds of boundary), else the
  ``lo`` end when it is C3_1; needs ``result`` from ``max_push(...,
  with_grad=True)``.

  Args:
    result: the :class:`PushResult`, leading dims ``...``.
    direction: ``(..., 3)`` the directions it was computed for.

  Returns:
    ``(grad, ok)``: ``grad`` ``(..., 3)`` d s* / d direction, tangent to the
    unit sphere at ``d`` [m/s per unit of direction]; ``ok`` ``(...)`` bool
    (False, and ``grad`` zero, where no end has a usable derivative or the
    search did not converge).
  """
  d = jnp.asarray(direction, result.s.dtype)
  d = d / jnp.maximum(jnp.linalg.norm(d, axis=-1, keepdims=True), 1e-30)
  dot_hi = jnp.sum(result.grad_hi * d, -1)
  dot_lo = jnp.sum(result.grad_lo * d, -1)
  exact_hi = (result.status_hi == Status.C1) | (result.status_hi == Status.C2)
  use_hi = exact_hi & (dot_hi < 0) & jnp.isfinite(dot_hi)
  use_lo = ~use_hi & (result.status_lo == Status.C3_1) & (dot_lo < 0) & jnp.isfinite(dot_lo)
  ok = result.converged & (use_hi | use_lo)
  grad_f = jnp.where(use_hi[..., None], result.grad_hi, result.grad_lo)
  dot = jnp.where(use_hi, dot_hi, dot_lo)
  s = jnp.where(use_hi, result.hi, result.lo)
  g = -s[..., None] * grad_f / jnp.where(ok, dot, -1.0)[..., None]
  g = g - jnp.sum(g * d, -1, keepdims=True) * d  # on the sphere's tangent plane
  g = jnp.where(ok[..., None] & jnp.all(jnp.isfinite(g), -1, keepdims=True), g, 0.0)
  return g, ok & jnp.all(g == g, -1)


def fibonacci_sphere(n: int, dtype=None) -> jax.Array:
  """``n`` nearly uniform unit vectors ``(n, 3)`` on the sphere (the Fibonacci lattice)."""
  dtype = dtype or jnp.result_type(float)
  i = jnp.arange(n, dtype=dtype) + 0.5
  z = 1.0 - 2.0 * i / n
  r = jnp.sqrt(jnp.maximum(1.0 - z * z, 0.0))
  phi = jnp.pi * (3.0 - jnp.sqrt(5.0)) * i
  return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), z], -1).astype(dtype)


def circle_directions(n: int, dtype=None) -> jax.Array:
  """``n`` evenly spaced horizontal unit vectors ``(n, 3)``."""
  dtype = dtype or jnp.result_type(float)
  a = 2 * jnp.pi * (jnp.arange(n, dtype=dtype) + 0.5) / n
  return jnp.stack([jnp.cos(a), jnp.sin(a), jnp.zeros_like(a)], -1)



class WorstPushResult(NamedTuple):
  """What :func:`worst_push` returns (leading dims ``...``, ``K = n_starts``).

  Attributes:
    s: ``(...)`` the smallest :func:`max_push` distance found over the
      directions tried [m/s]: the size of the worst push (an upper bound on the
      true minimum over directions). 0 for states not capturable at rest.
    direction: ``(..., 3)`` the unit direction that gave ``s``.
    status: ``(...)`` int32 :class:`PushStatus` of that direction's search
      (``AT_CAP``: every direction tried stayed capturable up to ``s_cap``).
    converged: ``(...)`` bool, ``status == CONVERGED``.
    s_starts: ``(..., K)`` the best distance of each start [m/s].
    directions: ``(..., K, 3)`` the best direction of each start.
    history: ``(n_steps, ...)`` ``s`` as it was after each step [m/s].
    path: ``(n_steps, ..., K, 3)`` the direction each start evaluated at each step.
    n_steps: ``()`` int32 optimizer steps (each start evaluates one direction per step).
    n_evals: ``(...)`` int32 calls of the capturability function, all starts
      and steps together.
    n_grad: ``(...)`` int32 (start, step) pairs that had an exact
      implicit-function gradient (the others took a zero gradient).
  """

  s: jax.Array
  direction: jax.Array
  status: jax.Array
  converged: jax.Array
  s_starts: jax.Array
  directions: jax.Array
  history: jax.Array
  path: jax.Array
  n_steps: jax.Array
  n_evals: jax.Array
  n_grad: jax.Array


def _normalize(u):
  return u / jnp.maximum(jnp.linalg.norm(u, axis=-1, keepdims=True), 1e-30)


@functools.partial(jax.jit, static_argnames=("n_starts", "n_steps", "horizontal", "max_steps", "config"))
def _worst_push_jit(state, gravity, learning_rate, tol, s_cap, warm, n_starts, n_steps, horizontal, max_steps,
                    config):
  batch, flat, _ = _flatten(state)
  dt = flat.com.dtype
  B, K = flat.com.shape[0], n_starts
  rep = jax.tree_util.tree_map(lambda x: jnp.repeat(x, K, axis=0), flat)
  starts = circle_directions(K, dt) if horizontal else fibonacci_sphere(K, dt)
  u0 = jnp.tile(starts, (B, 1))  # (B K, 3), start j of state b at row b K + j
  plane = jnp.array([1.0, 1.0, 0.0 if horizontal else 1.0], dt)
  sched = optax.cosine_decay_schedule(learning_rate, n_steps, alpha=0.02)
  opt = optax.adam(sched)
  gravity = jnp.asarray(gravity, dt)
  inf = jnp.full(B * K, jnp.inf, dt)

  def step(carry, i):
    u, opt_state, s_prev, best_s, best_d, best_st, n_evals, n_grad = carry
    d = _normalize(u * plane)
    # Warm start: the last distance, a little beyond (the bracket then usually
    # comes from one evaluation, with Newton models on both ends).
    s0 = jnp.where(jnp.isfinite(s_prev) & (s_prev > 0), s_prev * (1.0 + warm), 1.0)
    r = _search(rep, d, s0, gravity, tol, s_cap, newton=True, with_grad=True, max_steps=max_steps, config=config)
    g, ok = push_sensitivity(r, d)
    g = g * plane
    # An answer that is a valid distance: converged, or capturable up to the cap.
    valid = (r.status == PushStatus.CONVERGED) | (r.status == PushStatus.AT_CAP)
    s_val = jnp.where(valid, r.s, jnp.inf)
    better = s_val < best_s
    best_s = jnp.where(better, s_val, best_s)
    best_d = jnp.where(better[:, None], d, best_d)
    best_st = jnp.where(better | (i == 0), r.status, best_st)
    updates, opt_state = opt.update(g, opt_state, u)
    u = _normalize(optax.apply_updates(u, updates) * plane)
    hist = jnp.min(best_s.reshape(B, K), axis=1)
    carry = (u, opt_state, jnp.where(valid, r.s, s_prev), best_s, best_d, best_st, n_evals + r.n_evals,
             n_grad + ok.astype(jnp.int32))
    return carry, (hist, d.reshape(B, K, 3))

  carry0 = (u0, opt.init(u0), inf, inf, u0, jnp.zeros(B * K, jnp.int32), jnp.zeros(B * K, jnp.int32),
            jnp.zeros(B * K, jnp.int32))
  (u, _, _, best_s, best_d, best_st, n_evals, n_grad), (hist, path) = jax.lax.scan(step, carry0, jnp.arange(n_steps))
  s_starts = best_s.reshape(B, K)
  j = jnp.argmin(s_starts, axis=1)
  take = lambda x: jnp.take_along_axis(x.reshape((B, K) + x.shape[1:]),
                                       j.reshape((B, 1) + (1,) * (x.ndim - 1)), axis=1)[:, 0]
  status = take(best_st)
  s = take(best_s)
  # Not capturable at rest: every start says so; the worst push is 0.
  s = jnp.where(status == PushStatus.NOT_CAPTURABLE, 0.0, jnp.where(jnp.isfinite(s), s, 0.0))
  out = WorstPushResult(
      s=s, direction=take(best_d), status=status, converged=status == PushStatus.CONVERGED,
      s_starts=jnp.where(jnp.isfinite(s_starts), s_starts, 0.0), directions=best_d.reshape(B, K, 3),
      history=jnp.moveaxis(jnp.where(jnp.isfinite(hist), hist, 0.0), 0, 1), path=jnp.moveaxis(path, 0, 1),
      n_steps=jnp.zeros(B, jnp.int32), n_evals=n_evals.reshape(B, K).sum(1), n_grad=n_grad.reshape(B, K).sum(1))
  res = _unflatten(batch, out)  # every field has the batch first here
  # The step axis first, as documented.
  return res._replace(history=jnp.moveaxis(res.history, len(batch), 0), path=jnp.moveaxis(res.path, len(batch), 0),
                      n_steps=jnp.asarray(n_steps, jnp.int32))


def worst_push(state: CentroidalState, *, n_starts: int = 8, n_steps: int = 30, learning_rate: float = 0.1,
               horizontal: bool = False, tol: float = 1e-6, s_cap: float = 20.0, warm: float = 0.02,
               max_steps: int = 100, gravity=_GRAVITY, config: Config = Config()) -> WorstPushResult:
  """The smallest CoM-velocity change, over all directions, that makes ``state`` not capturable.

  Minimizes ``s*(d)`` (:func:`max_push`'s answer) over unit directions ``d``:
  3-D pushes on the whole sphere (the paper's pushes are velocity changes in
  3-D), or horizontal ones (``horizontal=True``, ``d_z = 0``). Each of
  ``n_starts`` starts (Fibonacci-lattice directions; evenly spaced on the
  circle when horizontal) runs ``n_steps`` steps of optax's Adam (cosine-decayed
  learning rate from ``learning_rate``) on an unnormalized ``u``, renormalized
  after each step; the gradient of ``s*`` comes from the implicit function
  theorem (:func:`push_sensitivity`), zero where no end of the bracket has an
  exact margin derivative. Every direction evaluated is a valid distance, so
  the answer is the smallest one seen. Each search is warm-started just past
  the start's previous distance (``s_init = (1 + warm) s_prev``).

  Args:
    state: a :class:`capjax.CentroidalState`, leading dims ``...``.
    n_starts, n_steps: starts per state and optimizer steps (fixed: the cost is
      ``n_starts * n_steps`` push searches per state).
    learning_rate: Adam's initial step [unit of direction, about radians].
    horizontal: restrict to horizontal pushes.
    tol, s_cap, max_steps, gravity, config: as for :func:`max_push`.

  Returns:
    A :class:`WorstPushResult` with leading dims ``...``.
  """
  dt = jnp.asarray(state.com).dtype
  return _worst_push_jit(state, gravity, jnp.asarray(learning_rate, dt), tol, s_cap, warm, n_starts, n_steps,
                         horizontal, max_steps, config)
