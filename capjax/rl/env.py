"""A push-recovery environment on the built-in humanoid, and a wrapper that adds the capjax terms to any env.

The interface follows Brax / MuJoCo Playground environments without depending
on either: ``reset(rng) -> State``, ``step(state, action) -> State``, with
``State`` a pytree holding ``data`` (an ``mjx.Data``), ``obs``, ``reward``,
``done`` (float 0/1, as Brax), ``metrics`` (a dict of per-step scalars) and
``info`` (a dict of whatever the env carries between steps: ``steps``,
``truncation``, ...). Both methods act on one environment; map them with
``jax.vmap``. An env also exposes ``mjx_model``, ``observation_size`` and
``action_size``. Auto-reset is the training loop's business
(:mod:`capjax.rl.ppo`), as with Brax's ``AutoResetWrapper``.

* :class:`PushRecoveryEnv`: the humanoid of a scene (``flat`` by default) starts
  at keyframe 0 with a random push (:func:`capjax.mjx.rollout.sample_pushes`:
  a generalized velocity that keeps the contact points still, CoM speed uniform
  in ``push_range``); an action is a residual on the joint targets of the PD
  posture controller (:func:`capjax.mjx.rollout.pd_controller`), held for
  ``n_frames`` physics steps; the episode ends when the pelvis drops below
  ``min_base_height`` (the usual height-based termination), the simulation
  diverges, or at ``episode_length`` steps (a truncation).
* :class:`CapturabilityWrapper`: adds :func:`capjax.rl.terms.capjax_terms` to the
  reward, the termination and the observation of any such env whose robot has
  a free-floating base, with one engine call per step.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from capjax.mjx import bridge, rollout, scenes
from capjax.rl import terms as rl_terms
from capjax.types import Status


@dataclasses.dataclass(frozen=True)
class State:
  """One environment's state (a pytree; add leading dims with ``jax.vmap``).

  Attributes:
    data: the ``mjx.Data`` after the last physics step.
    obs: ``(observation_size,)`` the observation.
    reward: ``()`` the reward of the last step (0 after reset).
    done: ``()`` 1.0 where the episode ended at the last step (terminated or
      truncated), else 0.0.
    metrics: ``name -> ()`` per-step quantities to log (the same keys after
      reset and step).
    info: ``name -> pytree`` what the env carries between steps (same keys and
      shapes after reset and step); ``truncation`` (1.0 where the episode hit
      its time limit without terminating) and ``steps`` are standard.
  """

  data: Any
  obs: jax.Array
  reward: jax.Array
  done: jax.Array
  metrics: Dict[str, jax.Array]
  info: Dict[str, Any]

  def replace(self, **changes) -> "State":
    return dataclasses.replace(self, **changes)


jax.tree_util.register_dataclass(State, data_fields=["data", "obs", "reward", "done", "metrics", "info"],
                                 meta_fields=[])


def put_data(model: mujoco.MjModel, data: mujoco.MjData, mjx_model=None):
  """``mjx.put_data(model, data)`` with every leaf in the dtype ``mjx.step`` gives it.

  Under float64 ``put_data`` keeps MuJoCo's int32 contact geom ids where
  ``mjx.step`` returns int64 ones; a ``lax.scan`` carry or an auto-reset select
  between a reset state and a stepped one needs them equal. The dtypes come from
  tracing one step (``jax.eval_shape``: no compilation); without float64 every
  integer is int32 on both sides and nothing needs tracing.
  """
  mx = mjx.put_model(model) if mjx_model is None else mjx_model
  d = mjx.put_data(model, data)
  if not jax.config.jax_enable_x64:
    return d
  out = jax.eval_shape(lambda d: mjx.step(mx, d), d)
  return jax.tree_util.tree_map(lambda x, o: x if x.dtype == o.dtype else x.astype(o.dtype), d, out)


class PushRecoveryEnv:
  """Push recovery of the built-in humanoid: residual joint targets on top of the PD posture controller.

  Episode: keyframe 0 of ``scene``, pushed by a random velocity (CoM speed
  uniform in ``push_range`` [m/s], contact points still); one step is
  ``n_frames`` physics steps (``dt = n_frames * timestep``, 10 ms by default)
  with the joint targets ``q0 + action_scale * clip(action, -1, 1)`` [rad]
  (clipped to the joint ranges) held by :func:`capjax.mjx.rollout.pd_controller`
  at every physics step.

  Reward per step: ``healthy_reward`` while not terminated, minus
  ``ctrl_cost * |a|^2`` and ``velocity_cost * |qvel|^2`` (coming to rest pays).
  Termination: pelvis height (``qpos[2]``) below ``min_base_height`` [m], or a
  non-finite state. Truncation: ``episode_length`` steps.

  Metrics: ``pelvis_height`` [m]; ``slide`` [m], the largest displacement of the
  keyframe's contact points (those of :func:`capjax.mjx.rollout.push_basis`);
  ``fell`` (1.0 / 0.0), the fall criterion of
  :func:`capjax.mjx.rollout.label_rollout` (``slide > slide_limit``, pelvis below
  ``min_base_height`` or a non-finite state), which evaluation uses; and the
  reward's parts. ``info['push_speed']`` is the push's CoM speed [m/s].

  Reset is cheap: every episode starts at keyframe 0, so its kinematics and
  contacts come once from MuJoCo's ``mj_forward`` (:func:`put_data`), and a reset
  only sets the push ``qvel`` and recomputes the velocity-dependent quantities
  that :func:`capjax.mjx.centroidal_state` reads (``mjx.com_vel``: ``cvel``,
  ``cdof_dot``); the first ``mjx.step`` recomputes everything else. The bias
  forces the first PD step compensates are the keyframe's at rest (gravity, no
  Coriolis terms of the push).

  After ``mjx.step`` the kinematic fields of ``data`` describe the start of the
  last physics step (``qpos`` / ``qvel`` its end), so ``slide`` and anything read
  through :func:`capjax.mjx.centroidal_state` lag by one physics step (2 ms).
  """

  def __init__(self, scene: str = "flat", *, n_frames: int = 5, episode_length: int = 150,
               push_range: Tuple[float, float] = (0.0, 1.5), action_scale: float = 0.3,
               min_base_height: float = 0.5, slide_limit: float = 0.1, healthy_reward: float = 1.0,
               ctrl_cost: float = 1e-2, velocity_cost: float = 1e-3, obs_velocity_scale: float = 0.1,
               controller: Optional[rollout.Controller] = None):
    if n_frames < 1 or episode_length < 1:
      raise ValueError(f"n_frames and episode_length must be >= 1, got {n_frames} and {episode_length}")
    lo, hi = push_range
    if not 0.0 <= lo <= hi:
      raise ValueError(f"need 0 <= push_range[0] <= push_range[1], got {push_range}")
    self.scene = scene
    self.model = scenes.load_scene(scene)
    self.mjx_model = mjx.put_model(self.model)
    self.n_frames, self.episode_length = int(n_frames), int(episode_length)
    self.push_range = (float(lo), float(hi))
    self.action_scale, self.min_base_height, self.slide_limit = action_scale, min_base_height, slide_limit
    self.healthy_reward, self.ctrl_cost, self.velocity_cost = healthy_reward, ctrl_cost, velocity_cost
    self.obs_velocity_scale = obs_velocity_scale
    self.controller = rollout.pd_controller() if controller is None else controller
    m = self.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    self._data0 = put_data(m, d, self.mjx_model)
    self._q0 = np.asarray(m.key_qpos[0])
    self._qadr, self._vadr = rollout.actuated_joints(m)
    jnt = np.asarray(m.actuator_trnid)[:, 0]
    self._target_lo, self._target_hi = m.jnt_range[jnt, 0], m.jnt_range[jnt, 1]
    self._basis = rollout.push_basis(m, self._q0)
    self._velocity_limits = scenes.joint_velocity_limits(m)

  @property
  def dt(self) -> float:
    """Control period [s]."""
    return self.n_frames * float(self.model.opt.timestep)

  @property
  def action_size(self) -> int:
    return int(self.model.nu)

  @property
  def observation_size(self) -> int:
    # pelvis height, pelvis quaternion, joint angles (relative to q0), qvel
    return 1 + 4 + int(self.model.nq) - 7 + int(self.model.nv)

  def sample_push(self, rng: jax.Array) -> jax.Array:
    """``(nv,)`` the push of ``reset(rng)``."""
    lo, hi = self.push_range
    return rollout.sample_pushes(rng, self._basis, 1, hi, self._velocity_limits, self._vadr, min_com_speed=lo)[0]

  def _obs(self, data) -> jax.Array:
    q, v = data.qpos, data.qvel
    q0 = jnp.asarray(self._q0, q.dtype)
    obs = jnp.concatenate([q[2:3] - q0[2:3], q[3:7], q[7:] - q0[7:], self.obs_velocity_scale * v])
    # a diverged simulation must not hand a nan to the policy (the episode ends there)
    return jnp.where(jnp.isfinite(obs), obs, 0.0)

  def _metrics(self, data, finite) -> Dict[str, jax.Array]:
    slide = rollout.contact_slide(self._basis, data)
    height = data.qpos[2]
    fell = ~finite | (slide > self.slide_limit) | (height < self.min_base_height)
    return {"pelvis_height": jnp.where(finite, height, 0.0), "slide": jnp.where(finite, slide, 0.0),
            "fell": fell.astype(height.dtype)}

  def reset(self, rng: jax.Array) -> State:
    d0 = self._data0
    dt = d0.qpos.dtype
    data = mjx.com_vel(self.mjx_model, d0.replace(qvel=self.sample_push(rng).astype(dt)))
    zero = jnp.zeros((), dt)
    metrics = {**self._metrics(data, jnp.array(True)), "reward_healthy": zero, "reward_ctrl": zero,
               "reward_velocity": zero}
    push_speed = jnp.linalg.norm(jnp.asarray(self._basis.com_jac, dt) @ data.qvel)
    info = {"steps": jnp.zeros((), jnp.int32), "truncation": zero, "push_speed": push_speed}
    return State(data=data, obs=self._obs(data), reward=zero, done=zero, metrics=metrics, info=info)

  def step(self, state: State, action: jax.Array) -> State:
    mx = self.mjx_model
    dt = state.data.qpos.dtype
    a = jnp.clip(action.astype(dt), -1.0, 1.0)
    q0 = jnp.asarray(self._q0, dt)
    residual = jnp.clip(q0[self._qadr] + self.action_scale * a, jnp.asarray(self._target_lo, dt),
                        jnp.asarray(self._target_hi, dt))
    target = q0.at[self._qadr].set(residual)

    def physics(d, _):
      return mjx.step(mx, d.replace(ctrl=self.controller(mx, d, target))), None

    data, _ = jax.lax.scan(physics, state.data, None, length=self.n_frames)
    finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
    metrics = self._metrics(data, finite)
    terminated = ~finite | (data.qpos[2] < self.min_base_height)
    steps = state.info["steps"] + 1
    truncated = (steps >= self.episode_length) & ~terminated
    healthy = self.healthy_reward * (1.0 - terminated.astype(dt))
    ctrl = -self.ctrl_cost * jnp.sum(a * a)
    vel = -self.velocity_cost * jnp.sum(jnp.where(finite, data.qvel, 0.0) ** 2)
    metrics.update(reward_healthy=healthy, reward_ctrl=ctrl, reward_velocity=vel)
    info = {**state.info, "steps": steps, "truncation": truncated.astype(dt)}
    done = (terminated | truncated).astype(dt)
    return state.replace(data=data, obs=self._obs(data), reward=healthy + ctrl + vel, done=done, metrics=metrics,
                         info=info)


#: The key of the wrapper's carry in ``State.info``.
INFO_KEY = "capjax"


class CapturabilityWrapper:
  """Adds the capjax reward, predicted-fall termination and observation to an env.

  ``env`` is any env of this module's interface whose ``mjx_model`` has a robot
  on a free joint (:func:`capjax.mjx.centroidal_state` finds it) and whose
  ``State.data`` is the ``mjx.Data`` after its physics steps. Per step, one call
  of :func:`capjax.rl.terms.capjax_terms` on ``state.data``, then:

  * ``reward``: ``env``'s reward plus ``reward_scale * u`` (bounded, never NaN);
  * ``terminate``: ``done`` also where a fall is predicted (``patience``
    consecutive steps with margin ``<= threshold``); ``info['truncation']`` is
    cleared there (a termination, not a time limit);
  * ``observe``: the observation gets :data:`capjax.rl.terms.OBS_SIZE` features
    appended (``[u, one_hot(status)]``).

  The metrics always get ``capjax_margin`` (the engine's raw margin; the 1000
  sentinel included), ``capjax_score`` (``u``), ``capjax_reward`` (the term,
  whether or not it is added), ``capjax_capturable``, ``capjax_warn``,
  ``capjax_predicted_fall``, ``capjax_invalid`` and ``capjax_airborne`` (floats); ``info['capjax']``
  carries the :class:`capjax.rl.terms.FallCarry`.
  """

  def __init__(self, env, config: rl_terms.TermsConfig = rl_terms.TermsConfig(), *, reward: bool = True,
               terminate: bool = True, observe: bool = True):
    bridge.root_body(env.mjx_model)  # raises for a model without a free-floating base
    self.env, self.config = env, config
    self.add_reward, self.terminate, self.observe = bool(reward), bool(terminate), bool(observe)

  def __getattr__(self, name):
    # Like Brax's wrappers: anything not defined here is the wrapped env's.
    if name == "env":
      raise AttributeError(name)
    return getattr(self.env, name)

  @property
  def observation_size(self) -> int:
    return self.env.observation_size + (rl_terms.OBS_SIZE if self.observe else 0)

  def _apply(self, state: State, info: Dict[str, Any], terms: rl_terms.Terms, after_step: bool) -> State:
    dt = state.reward.dtype
    res = terms.result
    metrics = {**state.metrics, "capjax_margin": res.margin.astype(dt), "capjax_score": terms.score.astype(dt),
               "capjax_reward": terms.reward.astype(dt), "capjax_capturable": res.capturable.astype(dt),
               "capjax_warn": terms.warn.astype(dt), "capjax_predicted_fall": terms.predicted_fall.astype(dt),
               "capjax_invalid": (res.status == Status.INVALID_INPUT).astype(dt),
               "capjax_airborne": (res.status == Status.NO_CONTACT).astype(dt)}
    info = {**info, INFO_KEY: terms.carry}
    reward, done = state.reward, state.done
    if after_step and self.add_reward:
      reward = reward + terms.reward.astype(dt)
    if after_step and self.terminate:
      fall = terms.predicted_fall.astype(dt)
      done = jnp.maximum(done, fall)
      if "truncation" in info:
        info["truncation"] = info["truncation"] * (1.0 - fall)
    obs = jnp.concatenate([state.obs, terms.observation.astype(state.obs.dtype)]) if self.observe else state.obs
    return state.replace(obs=obs, reward=reward, done=done, metrics=metrics, info=info)

  def reset(self, rng: jax.Array) -> State:
    state = self.env.reset(rng)
    terms = rl_terms.capjax_terms(self.env.mjx_model, state.data, rl_terms.init_carry(), self.config)
    return self._apply(state, state.info, terms, after_step=False)

  def step(self, state: State, action: jax.Array) -> State:
    info = dict(state.info)
    carry = info.pop(INFO_KEY)
    obs = state.obs[..., :self.env.observation_size] if self.observe else state.obs
    inner = self.env.step(state.replace(obs=obs, info=info), action)
    info = dict(inner.info)
    info.pop(INFO_KEY, None)
    terms = rl_terms.capjax_terms(self.env.mjx_model, inner.data, carry, self.config)
    return self._apply(inner, info, terms, after_step=True)
