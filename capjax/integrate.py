"""Closed-form integration of one linear piece of the 1-D dynamics (Appendix B).

On a piece the CoM obeys ``ddalpha = beta + gamma * alpha``. Write
``u = alpha - alpha0`` and ``a0 = beta + gamma * alpha0`` (the acceleration at the
start). Energy is conserved along the linear system, so the squared speed is a
quadratic in the distance travelled:

    dalpha(u)^2 = dalpha0^2 + 2 a0 u + gamma u^2.                      (E)

The stop (``dalpha = 0``, eq. 19) is the first positive root of (E), written in
cancellation-free forms: ``u* = dalpha0^2 / (-a0 + sqrt(a0^2 - gamma dalpha0^2))``
while decelerating (any sign of ``gamma``), ``u* = (a0 + sqrt(...)) / -gamma`` while
accelerating against a restoring slope (the only form that holds from rest,
as in the C3.3 restarts). The elapsed
time follows from the half-angle identity of the solution (18),

    tanh(omega t / 2) / omega = u / (dalpha0 + dalpha1),   omega = sqrt(gamma),

which is ``atanh`` for ``gamma > 0``, ``atan2`` for ``gamma < 0`` (the paper's
trigonometric case, also from rest to rest) and ``t = 2u / (dalpha0 + dalpha1)`` for ``gamma = 0`` (eq. 24).
Paper's branches become masks; no ``cosh``/``log`` of large arguments, and no
``beta / gamma`` that blows up as ``gamma -> 0``. These are the same solutions
as eqs. (18)-(24); the tests check them against the paper's formulas.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Piece(NamedTuple):
  """The outcome of integrating one piece.

  Attributes:
    du: distance travelled on the piece, ``>= 0`` [m].
    dalpha: speed at the end of the piece [m/s] (0 if it stopped).
    dt: time spent on the piece [s].
    stopped: bool, the speed reached 0 within the piece.
  """

  du: jax.Array
  dalpha: jax.Array
  dt: jax.Array
  stopped: jax.Array


def _safe_sqrt(x):
  # sqrt with a finite derivative at and below 0.
  pos = x > 0
  return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def stop_distance(dalpha0, a0, gamma):
  """Distance to the stop under ``ddalpha = a0 + gamma u``, and whether there is one.

  The stop is the smallest positive root of (E). Decelerating (``a0 < 0``) it is
  ``dalpha0^2 / (-a0 + sqrt(disc))``; accelerating but pulled back
  (``a0 >= 0``, ``gamma < 0``) it is the other root ``(a0 + sqrt(disc)) / -gamma``,
  the only one that exists for a walk started at rest (the C3.3 restarts),
  where the first form is ``0 / 0``. Both forms are free of cancellation.

  Returns ``(u_stop, stops)``; ``u_stop`` is meaningless where ``stops`` is False.
  """
  disc = a0 * a0 - gamma * dalpha0 * dalpha0
  root = _safe_sqrt(disc)
  decel = a0 < 0
  pulled = ~decel & (gamma < 0)
  stops = (decel & (disc >= 0)) | pulled
  u = jnp.where(decel, dalpha0 * dalpha0 / jnp.where(decel, root - a0, 1.0),
                (a0 + root) / jnp.where(pulled, -gamma, 1.0))
  return u, stops


def _elapsed(du, vsum, gamma):
  """Time to travel ``du >= 0`` on a piece whose start and end speeds sum to ``vsum >= 0``.

  The half-angle identity ``tanh(omega t / 2) / omega = du / vsum``. For
  ``gamma < 0`` it is written ``t = 2 atan2(w du, vsum) / w`` (``w = sqrt(-gamma)``),
  which also covers a swing from rest to rest (``vsum = 0``, ``t = pi / w``).
  """
  tau = du / jnp.where(vsum > 0, vsum, 1.0)
  z = gamma * tau * tau
  small = (vsum > 0) & (jnp.abs(z) < 1e-4)
  osc = (gamma < 0) & ~small
  hyp = (gamma > 0) & ~small & (vsum > 0)
  live = (du > 0) | (vsum > 0)
  w = jnp.sqrt(jnp.where(osc, -gamma, 1.0))
  on = osc & live
  t_osc = 2.0 * jnp.arctan2(jnp.where(on, w * du, 1.0), jnp.where(on, vsum, 1.0)) / w
  rz = jnp.sqrt(jnp.where(hyp, z, 0.5))
  # Near rz = 1 the time diverges (an asymptotic approach to an equilibrium).
  t_hyp = 2.0 * tau * jnp.arctanh(jnp.minimum(rz, 1.0 - 1e-7)) / rz
  zs = jnp.where(small, z, 0.0)
  t_series = 2.0 * tau * (1.0 + zs / 3.0 + zs * zs / 5.0)
  t = jnp.where(small, t_series, jnp.where(osc, t_osc, jnp.where(hyp, t_hyp, 0.0)))
  return jnp.where(live, t, 0.0)


def piece(dalpha0, a0, gamma, u_max) -> Piece:
  """Integrates from speed ``dalpha0 >= 0`` until the speed is 0 or ``u = u_max``.

  Args:
    dalpha0: speed at the start [m/s].
    a0: acceleration at the start, ``beta + gamma * alpha0`` [m/s^2].
    gamma: slope of the acceleration in alpha [1/s^2].
    u_max: length of the piece, ``alpha_bar - alpha0`` [m] (``>= 0``).
  """
  u_stop, stops = stop_distance(dalpha0, a0, gamma)
  stopped = stops & (u_stop <= u_max)
  du = jnp.where(stopped, u_stop, u_max)
  e_end = dalpha0 * dalpha0 + (2.0 * a0 + gamma * du) * du
  dalpha1 = jnp.where(stopped, 0.0, _safe_sqrt(e_end))
  dt = _elapsed(du, dalpha0 + dalpha1, gamma)
  return Piece(du=du, dalpha=dalpha1, dt=dt, stopped=stopped)
