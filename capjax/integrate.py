"""Closed-form integration of one linear piece of the 1-D dynamics (Appendix B).

On a piece the CoM obeys ``ddalpha = beta + gamma * alpha``. Write
``u = alpha - alpha0`` and ``a0 = beta + gamma * alpha0`` (the acceleration at the
start). Energy is conserved along the linear system, so the squared speed is a
quadratic in the distance travelled:

    dalpha(u)^2 = dalpha0^2 + 2 a0 u + gamma u^2.                      (E)

The stop (``dalpha = 0``, eq. 19) is the first positive root of (E), written in
the cancellation-free form ``u* = dalpha0^2 / (-a0 + sqrt(a0^2 - gamma dalpha0^2))``,
which holds for ``gamma > 0``, ``gamma < 0`` and ``gamma = 0`` alike. The elapsed
time follows from the half-angle identity of the solution (18),

    tanh(omega t / 2) / omega = u / (dalpha0 + dalpha1),   omega = sqrt(gamma),

which is ``atanh`` for ``gamma > 0``, ``atan`` for ``gamma < 0`` (the paper's
trigonometric case) and ``t = 2u / (dalpha0 + dalpha1)`` for ``gamma = 0`` (eq. 24).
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


def _half_angle_time_factor(z):
  """``F(z) = atanh(sqrt z) / sqrt z`` (z > 0), ``atan(sqrt -z) / sqrt -z`` (z < 0), ``F(0) = 1``."""
  small = jnp.abs(z) < 1e-4
  zs = jnp.where(small, 0.5, z)
  rz = jnp.sqrt(jnp.abs(zs))
  # Near z = 1 the time diverges (an asymptotic approach to an equilibrium).
  big = jnp.where(zs > 0, jnp.arctanh(jnp.minimum(rz, 1.0 - 1e-7)) / rz, jnp.arctan(rz) / rz)
  series = 1.0 + z / 3.0 + z * z / 5.0
  return jnp.where(small, series, big)


def stop_distance(dalpha0, a0, gamma):
  """Distance to the stop under ``ddalpha = a0 + gamma u``, and whether there is one.

  Returns ``(u_stop, stops)``; ``u_stop`` is meaningless where ``stops`` is False.
  """
  disc = a0 * a0 - gamma * dalpha0 * dalpha0
  denom = -a0 + _safe_sqrt(disc)
  stops = (disc >= 0) & (denom > 0)
  u = dalpha0 * dalpha0 / jnp.where(stops, denom, 1.0)
  return u, stops


def piece(dalpha0, a0, gamma, u_max) -> Piece:
  """Integrates from speed ``dalpha0 > 0`` until the speed is 0 or ``u = u_max``.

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
  vsum = dalpha0 + dalpha1
  tau = du / jnp.where(vsum > 0, vsum, 1.0)
  dt = jnp.where(vsum > 0, 2.0 * tau * _half_angle_time_factor(gamma * tau * tau), 0.0)
  return Piece(du=du, dalpha=dalpha1, dt=dt, stopped=stopped)
