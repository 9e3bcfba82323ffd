"""Contact placement: where to put a hand on a wall to maximize the capturability margin of pushed states.

:class:`HandOnWall` is a stance of fixed feet plus one square hand contact at
``p`` ``(2,)`` [m] on a wall (:func:`hand_on_wall` builds the default scene,
:func:`hand_contacts` the contacts); :func:`contact_objective` is the mean
clipped margin of a fixed set of pushed CoM velocities ``(N, 3)``.
:func:`optimize_contact` maximizes it by projected optax Adam (a
:class:`ContactResult`), :func:`grid_search_contact` evaluates it on an
``n x n`` grid of the box without gradients (a :class:`GridResult`), the check.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from capjax.capturability import capturability
from capjax.cones import concat_contacts, rectangle_contacts
from capjax.types import GRAVITY, Config, Contacts, _pytree

_GRAVITY = GRAVITY  # the default of every study


@_pytree
class HandOnWall:
  """A stance of fixed contacts plus one square hand contact that slides on a wall.

  The hand's centre is ``wall_point + p[0] * t + p[1] * b`` for the parameter
  ``p`` ``(2,)`` [m] (along-wall coordinate and height), kept in the box
  ``[lower, upper]``; its normal is the wall's ``n`` (into the robot).

  Attributes:
    com: ``(3,)`` CoM position [m].
    pushes: ``(N, 3)`` the CoM velocities judged, sampled once [m/s].
    feet: :class:`capjax.Contacts` ``(K_f,)``, the fixed contacts.
    wall_point: ``(3,)`` the wall's origin [m].
    wall_axes: ``(3, 3)`` columns ``t`` (along the wall), ``b`` (up the wall)
      and ``n`` (its normal, into the robot), orthonormal, ``t x b = n``.
    lower, upper: ``(2,)`` the box of ``p`` [m].
    hand_half: ``()`` half side of the square hand [m].
    hand_mu: ``()`` friction coefficient of the hand [-].
  """

  com: jax.Array
  pushes: jax.Array
  feet: Contacts
  wall_point: jax.Array
  wall_axes: jax.Array
  lower: jax.Array
  upper: jax.Array
  hand_half: jax.Array
  hand_mu: jax.Array


def hand_on_wall(key=None, n_pushes: int = 64, *, com=(0.0, 0.0, 0.9), wall_offset: float = 0.45,
                 speed=(0.3, 1.2), spread: float = 1.0, vertical: float = 0.2, mu_feet: float = 0.5,
                 mu_hand: float = 0.7, hand_half: float = 0.05, lower=(-0.5, 0.3), upper=(0.5, 1.6),
                 dtype=None) -> HandOnWall:
  """The default scene: two flat feet, a wall on the right, pushes towards it.

  Feet: 0.2 x 0.14 m soles at ``(0, +-0.1, 0)`` (``rectangle_contacts``). The
  wall is the plane ``y = -wall_offset``, normal ``+y``; ``p = (x, z)``. The
  ``n_pushes`` CoM velocities are drawn once from ``key``: horizontal speed
  uniform in ``speed`` [m/s], heading uniform within ``+-spread`` rad of
  ``-y`` (towards the wall, where the hand helps), vertical speed uniform in
  ``+-vertical`` [m/s].
  """
  dtype = jnp.dtype(dtype or jnp.result_type(float))
  key = jax.random.PRNGKey(0) if key is None else key
  eye = jnp.eye(3, dtype=dtype)
  feet = concat_contacts(rectangle_contacts(jnp.array([0.0, 0.1, 0.0], dtype), eye, 0.1, 0.07, mu=mu_feet),
                         rectangle_contacts(jnp.array([0.0, -0.1, 0.0], dtype), eye, 0.1, 0.07, mu=mu_feet))
  k1, k2, k3 = jax.random.split(key, 3)
  heading = -jnp.pi / 2 + jax.random.uniform(k1, (n_pushes,), dtype, -spread, spread)
  v = jax.random.uniform(k2, (n_pushes,), dtype, speed[0], speed[1])
  vz = jax.random.uniform(k3, (n_pushes,), dtype, -vertical, vertical)
  pushes = jnp.stack([v * jnp.cos(heading), v * jnp.sin(heading), vz], -1)
  # t = +x, b = +z, n = +y: the wall seen from the robot (t x b = -y would point
  # into the wall, so b is the height and the hand's tangents are t and n x t).
  axes = jnp.stack([jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0]), jnp.array([0.0, 1.0, 0.0])], 1)
  return HandOnWall(com=jnp.asarray(com, dtype), pushes=pushes, feet=feet,
                    wall_point=jnp.array([0.0, -wall_offset, 0.0], dtype), wall_axes=axes.astype(dtype),
                    lower=jnp.asarray(lower, dtype), upper=jnp.asarray(upper, dtype),
                    hand_half=jnp.asarray(hand_half, dtype), hand_mu=jnp.asarray(mu_hand, dtype))


def hand_contacts(problem: HandOnWall, p) -> Contacts:
  """The feet and the hand at ``p`` ``(..., 2)`` [m], leading dims ``...``."""
  p = jnp.asarray(p, problem.com.dtype)
  t, b, n = problem.wall_axes[:, 0], problem.wall_axes[:, 1], problem.wall_axes[:, 2]
  center = problem.wall_point + p[..., :1] * t + p[..., 1:2] * b
  # Sole frame of the hand: x edge along t, normal n (rectangle_contacts' convention).
  rot = jnp.stack([t, jnp.cross(n, t), n], -1)
  hand = rectangle_contacts(center, jnp.broadcast_to(rot, p.shape[:-1] + (3, 3)), problem.hand_half,
                            problem.hand_half, problem.hand_mu)
  feet = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, p.shape[:-1] + x.shape), problem.feet)
  return concat_contacts(feet, hand)


def contact_objective(problem: HandOnWall, p, *, margin_clip: float = 10.0, gravity=_GRAVITY,
                      config: Config = Config()):
  """The mean clipped margin of the pushed states with the hand at ``p`` ``(2,)``.

  ``mean_i min(margin_i, margin_clip)``: capturable pushes count their
  deceleration reserve [m/s^2] up to ``margin_clip`` (so that an unbounded
  deceleration, margin 1000, or a huge reserve cannot dominate the mean), the
  others their negative residual speed [m/s]. The units mix, as the margin's
  do; it is a surrogate whose gradient (exact for C1, C2, C3_1 pushes) moves the
  hand towards more reserve and fewer falls.

  Returns:
    ``(objective, result)``: a scalar and the engine's :class:`capjax.Result` ``(N,)``.
  """
  contacts = hand_contacts(problem, p)
  res = capturability(problem.com, problem.pushes, contacts, None, gravity, config=config)
  return jnp.mean(jnp.minimum(res.margin, margin_clip)), res


class ContactResult(NamedTuple):
  """What :func:`optimize_contact` returns.

  Attributes:
    p: ``(2,)`` the best hand position seen [m].
    value: ``()`` the objective there.
    p0, value0: the start and its objective.
    p_last: ``(2,)`` the last iterate [m].
    capturable0, capturable: ``()`` fraction of capturable pushes at ``p0`` and ``p``.
    history_p: ``(n_steps + 1, 2)`` iterates, the start first [m].
    history_value: ``(n_steps + 1,)`` the objective at each iterate.
    converged: ``()`` bool: the last ``5`` steps moved less than ``xtol``.
    n_steps: ``()`` int32 optimizer steps.
    n_evals: ``()`` int32 state evaluations of the engine (``(n_steps + 1) N``,
      each with two forward tangents).
  """

  p: jax.Array
  value: jax.Array
  p0: jax.Array
  value0: jax.Array
  p_last: jax.Array
  capturable0: jax.Array
  capturable: jax.Array
  history_p: jax.Array
  history_value: jax.Array
  converged: jax.Array
  n_steps: jax.Array
  n_evals: jax.Array


def _value_and_jacfwd(fn, p):
  """``fn(p) -> (value, aux)`` and ``d value / d p`` by ``p.size`` forward tangents (a small parameter)."""
  value, aux = fn(p)
  eye = jnp.eye(p.shape[-1], dtype=p.dtype)
  grads = jax.vmap(lambda t: jax.jvp(lambda q: fn(q)[0], (p,), (t,))[1])(eye)
  return value, aux, jnp.where(jnp.isfinite(grads), grads, 0.0)


@functools.partial(jax.jit, static_argnames=("n_steps", "config"))
def _optimize_contact_jit(problem, p0, learning_rate, margin_clip, xtol, gravity, n_steps, config):
  fn = lambda p: contact_objective(problem, p, margin_clip=margin_clip, gravity=gravity, config=config)
  opt = optax.adam(optax.cosine_decay_schedule(learning_rate, n_steps, alpha=0.02))
  lo, hi = problem.lower, problem.upper

  def step(carry, _):
    p, opt_state = carry
    value, res, g = _value_and_jacfwd(fn, p)
    updates, opt_state = opt.update(-g, opt_state, p)  # ascent
    p_new = jnp.clip(optax.apply_updates(p, updates), lo, hi)  # projected onto the box
    return (p_new, opt_state), (p, value, jnp.mean(res.capturable.astype(value.dtype)))

  p0 = jnp.clip(p0, lo, hi)
  (p_last, _), (ps, values, capt) = jax.lax.scan(step, (p0, opt.init(p0)), None, length=n_steps)
  v_last, r_last = fn(p_last)
  ps = jnp.concatenate([ps, p_last[None]])
  values = jnp.concatenate([values, v_last[None]])
  capt = jnp.concatenate([capt, jnp.mean(r_last.capturable.astype(v_last.dtype))[None]])
  values = jnp.where(jnp.isfinite(values), values, -jnp.inf)
  j = jnp.argmax(values)
  moves = jnp.linalg.norm(jnp.diff(ps[-6:], axis=0), axis=-1)
  n = problem.pushes.shape[0]
  return ContactResult(p=ps[j], value=values[j], p0=p0, value0=values[0], p_last=p_last, capturable0=capt[0],
                       capturable=capt[j], history_p=ps, history_value=values, converged=jnp.all(moves < xtol),
                       n_steps=jnp.asarray(n_steps, jnp.int32), n_evals=jnp.asarray((n_steps + 1) * n, jnp.int32))


def optimize_contact(problem: HandOnWall, p0=None, *, n_steps: int = 60, learning_rate: float = 0.05,
                     margin_clip: float = 10.0, xtol: float = 1e-3, gravity=_GRAVITY,
                     config: Config = Config()) -> ContactResult:
  """Moves the hand on the wall with optax to maximize :func:`contact_objective`.

  Projected Adam ascent (cosine-decayed learning rate from ``learning_rate``
  [m]; the iterate is clipped to the box after each step) for ``n_steps``
  steps, the gradient by two forward tangents through the engine's exact
  margin derivatives (zero for pushes in statuses without them). The answer
  is the best iterate seen.

  Args:
    problem: a :class:`HandOnWall` (:func:`hand_on_wall` builds the default).
    p0: ``(2,)`` the start [m]; default: the box's lower-left quarter point.
    n_steps: optimizer steps (fixed).
    learning_rate: Adam's initial step [m].
    margin_clip: see :func:`contact_objective`.
    xtol: ``converged`` if the last 5 steps each moved less [m].

  Returns:
    A :class:`ContactResult`.
  """
  dt = problem.com.dtype
  if p0 is None:
    p0 = problem.lower + 0.25 * (problem.upper - problem.lower)
  return _optimize_contact_jit(problem, jnp.asarray(p0, dt), jnp.asarray(learning_rate, dt),
                               jnp.asarray(margin_clip, dt), jnp.asarray(xtol, dt), jnp.asarray(gravity, dt),
                               n_steps, config)


class GridResult(NamedTuple):
  """What :func:`grid_search_contact` returns.

  Attributes:
    p: ``(2,)`` the best grid point [m].
    value: ``()`` its objective.
    xs, zs: ``(n,)`` the grid's coordinates along the wall and up it [m].
    values: ``(n, n)`` the objective, ``values[i, j]`` at ``(xs[j], zs[i])``.
    capturable: ``(n, n)`` fraction of capturable pushes.
    n_evals: ``()`` int32 state evaluations of the engine (``n^2 N``).
  """

  p: jax.Array
  value: jax.Array
  xs: jax.Array
  zs: jax.Array
  values: jax.Array
  capturable: jax.Array
  n_evals: jax.Array


@functools.partial(jax.jit, static_argnames=("n", "config"))
def _grid_jit(problem, margin_clip, gravity, n, config):
  lo, hi = problem.lower, problem.upper
  xs = jnp.linspace(lo[0], hi[0], n)
  zs = jnp.linspace(lo[1], hi[1], n)
  P = jnp.stack(jnp.meshgrid(xs, zs), -1)  # (n, n, 2), P[i, j] = (xs[j], zs[i])

  def row(p_row):  # (n, 2): one height, all along-wall positions, all pushes at once
    contacts = hand_contacts(problem, p_row[:, None, :])  # leading dims (n, 1)
    res = capturability(problem.com, problem.pushes[None], contacts, None, gravity, config=config)
    return jnp.mean(jnp.minimum(res.margin, margin_clip), -1), jnp.mean(res.capturable.astype(res.margin.dtype), -1)

  values, capt = jax.lax.map(row, P)
  k = jnp.argmax(jnp.where(jnp.isfinite(values), values, -jnp.inf))
  return GridResult(p=P.reshape(-1, 2)[k], value=values.reshape(-1)[k], xs=xs, zs=zs, values=values,
                    capturable=capt, n_evals=jnp.asarray(n * n * problem.pushes.shape[0], jnp.int32))


def grid_search_contact(problem: HandOnWall, n: int = 21, *, margin_clip: float = 10.0, gravity=_GRAVITY,
                        config: Config = Config()) -> GridResult:
  """:func:`contact_objective` on an ``n x n`` grid of the box, without gradients: the check of :func:`optimize_contact`."""
  dt = problem.com.dtype
  return _grid_jit(problem, jnp.asarray(margin_clip, dt), jnp.asarray(gravity, dt), n, config)
