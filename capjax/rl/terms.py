"""Capturability as a reward, a predicted-fall termination and an observation, for RL in MJX.

Every term starts from one engine call on the robot's centroidal state
(:func:`capjax.mjx.centroidal_state` + :func:`capjax.capturability`). The
engine's margin has mixed units and a few sentinels (see the README's result
table): ``>= 0`` in m/s^2 when capturable (``Config.max_margin = 1000`` for
unbounded deceleration), ``<= 0`` in m/s when not, and ``0`` for the statuses
that have no margin (``ZERO_VELOCITY``, ``C3_2_2``, ``C3_3``,
``NO_STATIC_REGION``, ``MAX_ITERATIONS``, ``INVALID_INPUT``, ``NO_CONTACT``). An RL signal
must not inherit that: a reward of 1000 for one lucky state, or a NaN, wrecks
a value function. So every term goes through one bounded **score** ``u`` in
``[-1, 1]`` (:func:`score`):

* a state with a verdict: ``tanh(margin / capturable_width)`` where the margin
  is ``>= 0``, ``tanh(margin / fall_width)`` where it is ``< 0`` (each side
  scaled in its own unit; continuous through 0, where the ``C3_1`` / ``C1``
  boundary is, and smooth on each side);
* ``ZERO_VELOCITY`` (at rest, measure zero in simulation): ``+1`` if the state
  is in static equilibrium (``capturable``), else ``-1``;
* ``NO_CONTACT`` (no active contact: airborne, a flight phase):
  ``no_contact_score`` (default ``-1``: with no contact the robot cannot stop
  without stepping, a fall risk);
* ``INVALID_INPUT`` (a non-finite or malformed state) and any non-finite
  margin: ``invalid_score`` (default ``-1``);
* ``C3_3`` and ``MAX_ITERATIONS`` (the engine does not know): ``unknown_score``
  (default ``0``: no information).

Then:

* :func:`reward`: ``reward_scale * u``, in ``[-reward_scale, reward_scale]``,
  finite for every input, and finite under ``jax.grad`` (non-finite margins are
  replaced *before* the ``tanh``, so no ``0 * nan`` reaches the gradient);
* :func:`termination`: a predicted fall after ``patience`` consecutive steps
  whose margin is ``<= threshold`` (default 0: "not capturable", the warning of
  :func:`capjax.mjx.rollout.label_rollout`), counted in a :class:`FallCarry`;
  ``NO_CONTACT`` and ``INVALID_INPUT`` warn, the unknown statuses do not,
  ``ZERO_VELOCITY`` warns when not in static equilibrium;
* :func:`observation`: ``[u, one_hot(status)]``, ``(..., OBS_SIZE)``.

Each is a pure function of ``(mjx_model, mjx_data)`` (and the carry);
:func:`capjax_terms` calls the engine once and returns all three, and the
``*_from_result`` functions take a :class:`capjax.Result` you already have.
``mjx_data`` is read as :func:`capjax.mjx.centroidal_state` reads it: after
``mjx.step`` its kinematics (and so the terms) describe the state at the start
of that physics step.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

import capjax
from capjax.mjx import bridge
from capjax.types import Config, Result, Status

#: Status values are 1..max(Status); the one-hot has one slot per value.
N_STATUS = max(int(s) for s in Status)

#: Size of :func:`observation`'s feature vector: the score and the status one-hot.
OBS_SIZE = 1 + N_STATUS

#: Statuses whose margin is no verdict (the engine did not decide).
UNKNOWN_STATUSES = (Status.C3_3, Status.MAX_ITERATIONS)


@dataclasses.dataclass(frozen=True)
class TermsConfig:
  """Settings of the capjax RL terms (static, hashable).

  Attributes:
    max_contacts: contact capacity ``K`` of the centroidal state (static); the
      deepest ``K`` active contacts are kept. 8 holds two soles' corners.
    contact_margin: contacts with ``dist <=`` this [m] are active.
    engine: the engine's :class:`capjax.Config`.
    reward_scale: the reward is ``reward_scale * u``; its bound.
    capturable_width: [m/s^2] margin at which a capturable state's score is
      ``tanh(1) = 0.76``. The humanoid standing still with small velocities has
      margins of about 2-3 m/s^2 (deceleration left); 1 keeps that well graded
      and saturates the 1000 sentinel.
    fall_width: [m/s] likewise for not-capturable states (their margin is the
      CoM speed the support could not kill); pushes that topple the humanoid
      leave a few tenths of m/s.
    no_contact_score: ``u`` of ``NO_CONTACT`` states (airborne).
    invalid_score: ``u`` of ``INVALID_INPUT`` states and non-finite margins.
    unknown_score: ``u`` of ``C3_3`` and ``MAX_ITERATIONS``.
    threshold: a step warns where the margin is ``<=`` this (margin units: m/s
      below 0, m/s^2 above). 0: not capturable.
    patience: consecutive warning steps that make a predicted fall (``k``).
  """

  max_contacts: int = 8
  contact_margin: float = bridge.DEFAULT_MARGIN
  engine: Config = Config()
  reward_scale: float = 1.0
  capturable_width: float = 1.0
  fall_width: float = 0.25
  no_contact_score: float = -1.0
  invalid_score: float = -1.0
  unknown_score: float = 0.0
  threshold: float = 0.0
  patience: int = 3

  def __post_init__(self):
    if self.capturable_width <= 0 or self.fall_width <= 0:
      raise ValueError(f"widths must be > 0, got {self.capturable_width} and {self.fall_width}")
    if self.patience < 1:
      raise ValueError(f"patience must be >= 1, got {self.patience}")
    for name in ("no_contact_score", "invalid_score", "unknown_score"):
      if not -1.0 <= getattr(self, name) <= 1.0:
        raise ValueError(f"{name} must lie in [-1, 1], got {getattr(self, name)}")


class FallCarry(NamedTuple):
  """What the termination signal carries from one step to the next.

  Attributes:
    count: ``(...)`` int32, consecutive warning steps so far, capped at
      ``patience`` (no overflow however long an episode runs).
  """

  count: jax.Array


def init_carry(shape=()) -> FallCarry:
  """A carry with no warning so far, leading dims ``shape``."""
  return FallCarry(count=jnp.zeros(shape, jnp.int32))


class Terms(NamedTuple):
  """The capjax terms of one step (leading dims ``...``).

  Attributes:
    result: the engine's :class:`capjax.Result`.
    score: ``(...)`` the bounded score ``u`` in ``[-1, 1]``.
    reward: ``(...)`` ``reward_scale * u``.
    warn: ``(...)`` bool, this step's margin was ``<= threshold`` (see module doc).
    predicted_fall: ``(...)`` bool, ``patience`` consecutive warnings.
    observation: ``(..., OBS_SIZE)`` ``[u, one_hot(status)]``.
    carry: the updated :class:`FallCarry`.
  """

  result: Result
  score: jax.Array
  reward: jax.Array
  warn: jax.Array
  predicted_fall: jax.Array
  observation: jax.Array
  carry: FallCarry


# --------------------------------------------------------------------------------------
# From a Result (no engine call).


def _flags(res: Result):
  status = res.status
  invalid = (status == Status.INVALID_INPUT) | ~jnp.isfinite(res.margin)
  unknown = jnp.zeros(status.shape, bool)
  for s in UNKNOWN_STATUSES:
    unknown = unknown | (status == s)
  at_rest = status == Status.ZERO_VELOCITY
  return invalid, unknown & ~invalid, at_rest & ~invalid, (status == Status.NO_CONTACT) & ~invalid


def score_from_result(res: Result, config: TermsConfig = TermsConfig()) -> jax.Array:
  """``(...)`` the bounded score ``u`` in ``[-1, 1]`` of each state (module doc)."""
  invalid, unknown, at_rest, airborne = _flags(res)
  # Non-finite margins are zeroed before the tanh, so the unselected branch of the
  # where below holds no nan for jax.grad to multiply by 0.
  m = jnp.where(jnp.isfinite(res.margin), res.margin, 0.0)
  width = jnp.where(m >= 0, config.capturable_width, config.fall_width).astype(m.dtype)
  u = jnp.tanh(m / width)
  u = jnp.where(at_rest, jnp.where(res.capturable, 1.0, -1.0), u)
  u = jnp.where(unknown, config.unknown_score, u)
  u = jnp.where(airborne, config.no_contact_score, u)
  return jnp.where(invalid, config.invalid_score, u).astype(m.dtype)


def reward_from_result(res: Result, config: TermsConfig = TermsConfig()) -> jax.Array:
  """``(...)`` ``reward_scale * u``: bounded by ``reward_scale``, never NaN."""
  return config.reward_scale * score_from_result(res, config)


def warning_from_result(res: Result, config: TermsConfig = TermsConfig()) -> jax.Array:
  """``(...)`` bool: does this step count towards a predicted fall?

  ``margin <= threshold``, except: ``NO_CONTACT`` and ``INVALID_INPUT`` (or a
  non-finite margin) always warn; ``C3_3`` and ``MAX_ITERATIONS`` never do (no evidence);
  ``ZERO_VELOCITY`` warns when the state is not in static equilibrium.
  """
  invalid, unknown, at_rest, airborne = _flags(res)
  m = jnp.where(jnp.isfinite(res.margin), res.margin, 0.0)
  warn = (m <= config.threshold) | airborne
  warn = jnp.where(at_rest, ~res.capturable, warn)
  return jnp.where(invalid, True, jnp.where(unknown, False, warn))


def termination_from_result(res: Result, carry: FallCarry, config: TermsConfig = TermsConfig()):
  """``(predicted_fall (...) bool, carry)``: ``patience`` consecutive warnings (see :func:`warning_from_result`).

  A step without a warning resets the count.
  """
  warn = warning_from_result(res, config)
  count = jnp.where(warn, jnp.minimum(carry.count + 1, config.patience), 0).astype(jnp.int32)
  return count >= config.patience, FallCarry(count=count)


def observation_from_result(res: Result, config: TermsConfig = TermsConfig()) -> jax.Array:
  """``(..., OBS_SIZE)`` features: the score ``u`` and the status one-hot (slot ``status - 1``)."""
  u = score_from_result(res, config)
  onehot = jax.nn.one_hot(res.status - 1, N_STATUS, dtype=u.dtype)
  return jnp.concatenate([u[..., None], onehot], axis=-1)


def terms_from_result(res: Result, carry: Optional[FallCarry] = None, config: TermsConfig = TermsConfig()) -> Terms:
  """All terms from one :class:`capjax.Result` (``carry`` default: :func:`init_carry`)."""
  if carry is None:
    carry = init_carry(res.status.shape)
  u = score_from_result(res, config)
  warn = warning_from_result(res, config)
  done, carry = termination_from_result(res, carry, config)
  return Terms(result=res, score=u, reward=config.reward_scale * u, warn=warn, predicted_fall=done,
               observation=observation_from_result(res, config), carry=carry)


# --------------------------------------------------------------------------------------
# From MJX data.


def evaluate(mjx_model, mjx_data, config: TermsConfig = TermsConfig()) -> Result:
  """The engine's :class:`capjax.Result` on the robot's centroidal state (leading dims of ``mjx_data``)."""
  state = bridge.centroidal_state(mjx_model, mjx_data, max_contacts=config.max_contacts,
                                  margin=config.contact_margin)
  return capjax.capturability(state, config=config.engine)


def capjax_terms(mjx_model, mjx_data, carry: Optional[FallCarry] = None,
                 config: TermsConfig = TermsConfig()) -> Terms:
  """Reward, predicted-fall termination and observation from one engine call.

  Args:
    mjx_model: ``mjx.Model`` of a scene whose robot has a free-floating base.
    mjx_data: ``mjx.Data`` after ``mjx.forward`` / ``mjx.step`` (leading dims
      ``...`` allowed, or map with ``jax.vmap``).
    carry: the previous step's :class:`FallCarry` (default: a fresh one).
    config: :class:`TermsConfig` (static).

  Returns:
    :class:`Terms`. Pure JAX: jit, vmap and grad safe.
  """
  return terms_from_result(evaluate(mjx_model, mjx_data, config), carry, config)


def reward(mjx_model, mjx_data, config: TermsConfig = TermsConfig()) -> jax.Array:
  """``(...)`` the capjax reward of MJX data (:func:`reward_from_result`)."""
  return reward_from_result(evaluate(mjx_model, mjx_data, config), config)


def termination(mjx_model, mjx_data, carry: FallCarry, config: TermsConfig = TermsConfig()):
  """``(predicted_fall, carry)`` of MJX data (:func:`termination_from_result`)."""
  return termination_from_result(evaluate(mjx_model, mjx_data, config), carry, config)


def observation(mjx_model, mjx_data, config: TermsConfig = TermsConfig()) -> jax.Array:
  """``(..., OBS_SIZE)`` capjax features of MJX data (:func:`observation_from_result`)."""
  return observation_from_result(evaluate(mjx_model, mjx_data, config), config)
