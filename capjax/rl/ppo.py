"""A compact PPO (Schulman et al. 2017) for the envs of :mod:`capjax.rl.env`, on optax.

Standard pieces, nothing clever: a Gaussian policy (MLP mean, state-independent
log standard deviation; the env clips actions) and a separate MLP value
function; running observation normalization; rollouts of ``unroll_length``
steps as one ``lax.scan`` over time of the ``jax.vmap``-ed env step; GAE;
the clipped surrogate objective with a value loss and an entropy bonus; shuffled
minibatches over several epochs (``lax.scan`` again); Adam with global-norm
gradient clipping.

Episodes run across iterations. An env whose episode ended is reset inside
the rollout, from a fresh key, so every episode gets its own start (here: its
own push; Brax's ``AutoResetWrapper`` returns to a stored first state instead,
which with a predicted-fall termination would replay the same hopeless push
every few steps). Time-limit truncations bootstrap from the value of the true
next observation (the one before the reset), terminations do not.

:class:`PPO` compiles two programs per env: the rollout (the env's reset is
compiled only there) and the update. Evaluation reuses the rollout program
(deterministic actions, no resets), so a tiny run on CPU spends most of its
time compiling those two.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np
import optax


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """PPO settings (static).

  Attributes:
    num_envs: environments stepped in parallel (``vmap``).
    unroll_length: steps per environment per iteration (``lax.scan``).
    num_iterations: rollout + update rounds; the budget is ``num_iterations *
      num_envs * unroll_length`` env steps.
    update_epochs: passes over each iteration's batch.
    num_minibatches: minibatches per pass (must divide ``num_envs * unroll_length``).
    learning_rate: Adam step size.
    gamma: discount per env step.
    gae_lambda: GAE's lambda.
    clip_eps: PPO's ratio clip.
    entropy_coef, value_coef: weights of the entropy bonus and the value loss.
    max_grad_norm: global-norm gradient clip.
    hidden: hidden layer sizes of both MLPs (tanh).
    init_log_std: initial log standard deviation of the actions.
    normalize_observations: running mean / variance normalization of the inputs.
  """

  num_envs: int = 256
  unroll_length: int = 32
  num_iterations: int = 100
  update_epochs: int = 4
  num_minibatches: int = 8
  learning_rate: float = 3e-4
  gamma: float = 0.97
  gae_lambda: float = 0.95
  clip_eps: float = 0.2
  entropy_coef: float = 1e-3
  value_coef: float = 0.5
  max_grad_norm: float = 1.0
  hidden: Tuple[int, ...] = (128, 128)
  init_log_std: float = -1.0
  normalize_observations: bool = True

  def __post_init__(self):
    if (self.num_envs * self.unroll_length) % self.num_minibatches:
      raise ValueError(f"num_minibatches ({self.num_minibatches}) must divide num_envs * unroll_length "
                       f"({self.num_envs} * {self.unroll_length})")

  @property
  def env_steps_per_iteration(self) -> int:
    return self.num_envs * self.unroll_length


class Params(NamedTuple):
  """Network weights: ``policy`` and ``value`` are lists of ``(w, b)`` layers."""

  policy: List[Tuple[jax.Array, jax.Array]]
  log_std: jax.Array
  value: List[Tuple[jax.Array, jax.Array]]


class Normalizer(NamedTuple):
  """Running observation statistics (Chan et al.'s parallel update)."""

  mean: jax.Array
  var: jax.Array
  count: jax.Array


class Transition(NamedTuple):
  """One rollout, leading dims ``(T, N)`` (time, env)."""

  obs: jax.Array
  action: jax.Array
  logp: jax.Array
  reward: jax.Array
  done: jax.Array
  terminated: jax.Array
  next_obs: jax.Array


class TrainResult(NamedTuple):
  """What :meth:`PPO.train` returns: the final weights and normalizer, and one log dict per iteration."""

  params: Params
  normalizer: Normalizer
  history: List[Dict[str, float]]


def _mlp_init(rng: np.random.Generator, sizes: Sequence[int], last_scale: float):
  """Orthogonal weights (gain sqrt(2), ``last_scale`` for the head), zero biases."""
  layers = []
  dt = jnp.result_type(float)
  for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
    scale = last_scale if i == len(sizes) - 2 else math.sqrt(2.0)
    q, r = np.linalg.qr(rng.standard_normal((max(n_in, n_out), min(n_in, n_out))))
    q = q * np.sign(np.diag(r))
    w = q if n_in >= n_out else q.T
    layers.append((jnp.asarray(scale * w, dt), jnp.zeros((n_out,), dt)))
  return layers


def _mlp(layers, x):
  for w, b in layers[:-1]:
    x = jnp.tanh(x @ w + b)
  w, b = layers[-1]
  return x @ w + b


def init_params(key, obs_size: int, action_size: int, config: PPOConfig) -> Params:
  """Orthogonal initialization; a small policy head (near-zero residual actions at first).

  Drawn on the host by NumPy from ``key``'s bits (a jitted or eager initializer
  costs a second or two of compilation on CPU, for nothing).
  """
  rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).tolist())
  return Params(policy=_mlp_init(rng, (obs_size, *config.hidden, action_size), 0.01),
                log_std=jnp.full((action_size,), config.init_log_std, jnp.result_type(float)),
                value=_mlp_init(rng, (obs_size, *config.hidden, 1), 1.0))


def init_normalizer(obs_size: int) -> Normalizer:
  dt = jnp.result_type(float)
  return Normalizer(mean=jnp.zeros(obs_size, dt), var=jnp.ones(obs_size, dt), count=jnp.zeros((), dt))


def update_normalizer(norm: Normalizer, obs: jax.Array) -> Normalizer:
  """Adds a batch ``(B, obs_size)`` to the running mean and variance."""
  n = jnp.asarray(obs.shape[0], norm.count.dtype)
  mean, var = jnp.mean(obs, 0), jnp.var(obs, 0)
  total = norm.count + n
  delta = mean - norm.mean
  new_mean = norm.mean + delta * n / total
  m2 = norm.var * norm.count + var * n + delta ** 2 * norm.count * n / total
  return Normalizer(mean=new_mean, var=m2 / total, count=total)


def normalize(norm: Normalizer, obs: jax.Array) -> jax.Array:
  return jnp.clip((obs - norm.mean) / jnp.sqrt(norm.var + 1e-8), -10.0, 10.0)


def _logp(mean, log_std, action):
  z = (action - mean) / jnp.exp(log_std)
  return -0.5 * jnp.sum(z * z + 2.0 * log_std + jnp.log(2.0 * jnp.pi), axis=-1)


def gae(reward, value, next_value, terminated, done, gamma: float, lam: float):
  """Generalized advantage estimates and value targets, all ``(T, N)``.

  ``next_value`` is the value of the observation each step led to (before any
  reset); a termination cuts the bootstrap, any end of episode cuts the trace.
  """
  delta = reward + gamma * (1.0 - terminated) * next_value - value

  def back(acc, x):
    d, end = x
    acc = d + gamma * lam * (1.0 - end) * acc
    return acc, acc

  _, adv = jax.lax.scan(back, jnp.zeros_like(delta[0]), (delta, done), reverse=True)
  return adv, adv + value


def _select(done, a, b):
  """Per env: ``a`` where ``done (N,)``, else ``b`` (pytrees of leading dim N)."""
  return jax.tree_util.tree_map(lambda x, y: jnp.where(done.reshape(done.shape + (1,) * (x.ndim - 1)), x, y), a, b)


class PPO:
  """PPO on one env (see the module doc). ``train`` returns the weights; ``evaluate`` runs them.

  Args:
    env: an env of :mod:`capjax.rl.env`'s interface (``reset``, ``step``,
      ``observation_size``, ``action_size``).
    config: :class:`PPOConfig`.
  """

  def __init__(self, env, config: PPOConfig = PPOConfig()):
    self.env, self.config = env, config
    self.optimizer = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.learning_rate))
    self._collect = jax.jit(self._collect_impl)
    self._update = jax.jit(self._update_impl)
    # The rollout's first call restarts every env; the state it replaces is this placeholder
    # of the batched State's structure (zeros, never stepped).
    keys = jax.eval_shape(lambda k: jax.random.split(k, config.num_envs), jax.random.PRNGKey(0))
    shapes = jax.eval_shape(jax.vmap(env.reset), keys)
    self._blank = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)

  @staticmethod
  def act(params: Params, norm: Normalizer, obs: jax.Array, key: Optional[jax.Array] = None) -> jax.Array:
    """Actions ``(..., action_size)`` for observations ``(..., obs_size)``: the mean, or a sample given ``key``."""
    mean = _mlp(params.policy, normalize(norm, obs))
    if key is None:
      return mean
    return mean + jax.random.normal(key, mean.shape, mean.dtype) * jnp.exp(params.log_std)

  def _collect_impl(self, params, norm, env_state, start_keys, key, deterministic, reset_on_done, restart):
    """``unroll_length`` steps of ``num_envs`` envs: ``(env_state, Transition, metrics (T, N) each)``.

    Before each step, an env whose episode ended at the previous step (``done``)
    starts a new one from ``reset`` of a fresh key (if ``reset_on_done``), and
    with ``restart`` every env starts from ``reset(start_keys[i])`` at the first
    step (the state passed in is then ignored). ``deterministic``: mean actions.
    One ``reset`` in the program serves both (an engine call fewer to compile
    than two), and it runs only at the steps where some env needs it.
    """
    n = self.config.num_envs
    step, reset = jax.vmap(self.env.step), jax.vmap(self.env.reset)

    def body(s, x):
      t, k = x
      k_act, k_reset = jax.random.split(k)
      first = (t == 0) & restart
      need = ((s.done > 0) & reset_on_done) | first
      keys = jnp.where(first, start_keys, jax.random.split(k_reset, n))
      s = jax.lax.cond(jnp.any(need), lambda s: _select(need, reset(keys), s), lambda s: s, s)
      mean = _mlp(params.policy, normalize(norm, s.obs))
      noise = jax.random.normal(k_act, mean.shape, mean.dtype) * jnp.exp(params.log_std)
      action = jnp.where(deterministic, mean, mean + noise)
      nxt = step(s, action)
      trunc = nxt.info.get("truncation", jnp.zeros_like(nxt.done))
      tr = Transition(obs=s.obs, action=action, logp=_logp(mean, params.log_std, action), reward=nxt.reward,
                      done=nxt.done, terminated=nxt.done * (1.0 - trunc), next_obs=nxt.obs)
      metrics = {**nxt.metrics, "reward": nxt.reward, "done": nxt.done, "terminated": tr.terminated}
      return nxt, (tr, metrics)

    T = self.config.unroll_length
    env_state, (tr, metrics) = jax.lax.scan(body, env_state, (jnp.arange(T), jax.random.split(key, T)))
    return env_state, tr, metrics

  def _loss(self, params, norm, batch, adv, ret):
    obs = normalize(norm, batch.obs)
    mean = _mlp(params.policy, obs)
    logp = _logp(mean, params.log_std, batch.action)
    ratio = jnp.exp(logp - batch.logp)
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    eps = self.config.clip_eps
    policy_loss = -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - eps, 1.0 + eps) * adv))
    value = _mlp(params.value, obs)[..., 0]
    value_loss = 0.5 * jnp.mean((value - ret) ** 2)
    entropy = jnp.sum(params.log_std + 0.5 * jnp.log(2.0 * jnp.pi * jnp.e))
    total = policy_loss + self.config.value_coef * value_loss - self.config.entropy_coef * entropy
    approx_kl = jnp.mean((ratio - 1.0) - jnp.log(ratio))
    return total, {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy, "approx_kl": approx_kl}

  def _update_impl(self, params, opt_state, norm, tr: Transition, key):
    cfg = self.config
    if cfg.normalize_observations:
      norm = update_normalizer(norm, tr.obs.reshape(-1, tr.obs.shape[-1]))
    value = lambda o: _mlp(params.value, normalize(norm, o))[..., 0]
    adv, ret = gae(tr.reward, value(tr.obs), value(tr.next_obs), tr.terminated, tr.done, cfg.gamma, cfg.gae_lambda)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])
    data = (jax.tree_util.tree_map(flat, tr), flat(adv), flat(ret))
    n = cfg.env_steps_per_iteration

    def minibatch(carry, mb):
      p, o = carry
      (_, logs), grads = jax.value_and_grad(self._loss, has_aux=True)(p, norm, *mb)
      updates, o = self.optimizer.update(grads, o, p)
      return (optax.apply_updates(p, updates), o), logs

    def epoch(carry, k):
      perm = jax.random.permutation(k, n)
      split = lambda x: x[perm].reshape((cfg.num_minibatches, -1) + x.shape[1:])
      return jax.lax.scan(minibatch, carry, jax.tree_util.tree_map(split, data))

    (params, opt_state), logs = jax.lax.scan(epoch, (params, opt_state), jax.random.split(key, cfg.update_epochs))
    return params, opt_state, norm, jax.tree_util.tree_map(jnp.mean, logs)

  def train(self, key: jax.Array, progress: Optional[Callable[[int, Dict[str, float]], None]] = None) -> TrainResult:
    """Runs ``num_iterations`` rounds from ``key``; ``progress(iteration, log)`` after each."""
    cfg, env = self.config, self.env
    k_params, key = jax.random.split(key)
    params = init_params(k_params, env.observation_size, env.action_size, cfg)
    norm = init_normalizer(env.observation_size)
    opt_state = self.optimizer.init(params)
    env_state = self._blank
    history = []
    for it in range(cfg.num_iterations):
      key, k_start, k_roll, k_upd = jax.random.split(key, 4)
      t0 = time.perf_counter()
      start = jax.random.split(k_start, cfg.num_envs)
      env_state, tr, metrics = self._collect(params, norm, env_state, start, k_roll, False, True, it == 0)
      params, opt_state, norm, logs = self._update(params, opt_state, norm, tr, k_upd)
      log = {k: float(v) for k, v in logs.items()}
      log.update({k: float(jnp.mean(v)) for k, v in metrics.items()})
      log["seconds"] = time.perf_counter() - t0
      log["env_steps"] = (it + 1) * cfg.env_steps_per_iteration
      history.append(log)
      if progress is not None:
        progress(it, log)
    return TrainResult(params=params, normalizer=norm, history=history)

  def evaluate(self, params: Params, norm: Normalizer, keys: jax.Array, n_steps: int) -> Dict[str, np.ndarray]:
    """Deterministic rollouts of ``n_steps`` steps from ``reset(keys[i])``, without resets.

    The rollout program of training is reused (``keys`` is run ``num_envs`` at a
    time, padded). Returns NumPy arrays ``(n,)``: ``fell`` (the env's ``fell``
    metric at any step), ``fall_step`` (first such step, ``-1`` without a fall),
    ``push_speed`` (``info['push_speed']`` where the env has it, else nan) and
    ``return`` (undiscounted, over all ``n_steps``, episode ends ignored), and
    ``metrics``: name -> ``(n, n_steps)``.
    """
    n, N, T = len(keys), self.config.num_envs, self.config.unroll_length
    pad = (-n) % N
    keys = jnp.concatenate([keys, jnp.repeat(keys[-1:], pad, 0)]) if pad else keys
    per_chunk = []
    for c in range(0, n + pad, N):
      s, steps = self._blank, []
      for j in range(-(-n_steps // T)):
        s, _, m = self._collect(params, norm, s, keys[c:c + N], jax.random.PRNGKey(0), True, False, j == 0)
        steps.append(jax.tree_util.tree_map(np.asarray, m))
      push = np.asarray(s.info["push_speed"]) if "push_speed" in s.info else np.full(N, np.nan)
      m = {k: np.concatenate([x[k] for x in steps])[:n_steps].T for k in steps[0]}  # (N, n_steps)
      per_chunk.append((m, push))
    metrics = {k: np.concatenate([m[k] for m, _ in per_chunk])[:n] for k in per_chunk[0][0]}
    fell = metrics["fell"] > 0
    return {"fell": fell.any(-1), "fall_step": np.where(fell.any(-1), fell.argmax(-1), -1),
            "push_speed": np.concatenate([p for _, p in per_chunk])[:n], "return": metrics["reward"].sum(-1),
            "metrics": metrics}


def zero_policy(params: Params) -> Params:
  """The same weights with a zero policy head: the mean action is 0 (here: the PD controller alone)."""
  (w, b) = params.policy[-1]
  return params._replace(policy=params.policy[:-1] + [(jnp.zeros_like(w), jnp.zeros_like(b))])
