"""The verdict: Fig. 3's decision tree over the stages' outcomes, and the margin of Sec. III-D.

The stages (:mod:`capjax.walk`, :mod:`capjax.static`, :mod:`capjax.reversal`)
each end in a named outcome per state; :func:`decide` reads them in the order
of the paper's tree (the first branch that holds wins) and gives the
:class:`capjax.Status` and the label, :func:`margin` the capturability margin.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from capjax.reversal import Settle
from capjax.types import Status
from capjax.walk import End


class Outcomes(NamedTuple):
  """What the stages found, per state (all ``(B,)``)."""

  invalid: jax.Array  # bool: non-finite input, mu <= 0, a zero normal, mass <= 0 or zero gravity
  no_contact: jax.Array  # bool: no active contact (airborne)
  zero_vel: jax.Array  # bool: speed <= Config.zero_velocity_tol
  walk: jax.Array  # End: stage 1's walk (Algorithm 1)
  static_timeout: jax.Array  # bool: stage 2 hit its cap
  static_feasible: jax.Array  # bool: stage 2 found a static point on the line (or c0 is static)
  in_interval: jax.Array  # bool: the walk stopped inside [s_min, s_max] (C3.1)
  beyond: jax.Array  # bool: it stopped beyond s_max (C3.3)
  reversal: jax.Array  # Settle: stage 5's restarts
  walk_back: jax.Array  # End: stage 3's walk (Algorithm 2), End.C1 where it reached s_min moving
  reached: jax.Array  # bool: C3.2 and Algorithm 2 reached s_min (C3.2.1)
  repair: jax.Array  # End: stage 4's repair to s_min
  short: jax.Array  # bool: C3.2 and Algorithm 2 stopped short of s_min (C3.2.2)


def decide(o: Outcomes):
  """``(status (B,) int32, capturable (B,) bool)`` from the stages' outcomes (Fig. 3).

  Inputs that cannot be judged come first, then zero velocity, then the main
  walk (C1, C2), the static interval (C3.1, C3.3 and its restarts) and the
  walk back (C3.2.1, C3.2.2). Any cap reached on the way is MAX_ITERATIONS.
  """
  S = Status
  status = jnp.select(
      [o.invalid, o.no_contact, o.zero_vel, o.walk == End.TIMEOUT, o.walk == End.C1, o.walk == End.C2,
       o.static_timeout, ~o.static_feasible, o.in_interval,
       o.beyond & (o.reversal == Settle.TIMEOUT), o.beyond & (o.reversal == Settle.CAPTURABLE),
       o.beyond & (o.reversal == Settle.FALLS), o.beyond,
       (o.walk_back == End.TIMEOUT) | (o.reached & (o.repair == End.TIMEOUT)), o.reached, o.short,
       o.walk_back == End.C2],
      [S.INVALID_INPUT, S.NO_CONTACT, S.ZERO_VELOCITY, S.MAX_ITERATIONS, S.C1, S.C2,
       S.MAX_ITERATIONS, S.NO_STATIC_REGION, jnp.where(o.walk == End.UNBOUNDED, S.UNBOUNDED_DECELERATION, S.C3_1),
       S.MAX_ITERATIONS, S.C3_3_CAPTURABLE,
       S.C3_3_NOT_CAPTURABLE, S.C3_3,
       S.MAX_ITERATIONS, S.C3_2_1, S.C3_2_2,
       S.C2],
      S.MAX_ITERATIONS).astype(jnp.int32)
  capturable = ((status == S.C3_1) | (status == S.C3_2_1) | (status == S.UNBOUNDED_DECELERATION)
                | (status == S.C3_3_CAPTURABLE) | ((status == S.ZERO_VELOCITY) & o.static_feasible))
  return status, capturable


def margin(status, back, dalpha, dalpha_back, acc, margin_32, margin_rev, max_margin):
  """The margin of Sec. III-D from the loops' values, before its sign is clamped to the label (``(B,)``).

  Capturable: ``-ddalpha_min`` at the stop (``max_margin`` where the
  deceleration is unbounded; stage 4's value for C3.2.1). Not capturable:
  ``-dalpha`` where the walk ended (``back``: Algorithm 2's walk, for C3.2).
  After restarts (C3.3 settled): theirs. Else 0.

  Args:
    status: ``(B,)`` from :func:`decide`; back: ``(B,)`` bool, the C3.2 states.
    dalpha, dalpha_back, acc: ``(B,)`` the main walk's end speed, Algorithm
      2's, and ``ddalpha`` at the main walk's stop.
    margin_32, margin_rev: ``(B,)`` stage 4's and stage 5's margins.
  """
  S = Status
  is_rev = (status == S.C3_3_CAPTURABLE) | (status == S.C3_3_NOT_CAPTURABLE)
  return jnp.select(
      [status == S.C1, status == S.C2, status == S.C3_1, status == S.UNBOUNDED_DECELERATION, status == S.C3_2_1,
       is_rev],
      [-dalpha, -jnp.where(back, dalpha_back, dalpha), -acc, jnp.full(status.shape, max_margin, acc.dtype),
       margin_32, margin_rev],
      0.0)
