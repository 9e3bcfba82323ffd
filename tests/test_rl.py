"""capjax.rl: the bounded reward, the predicted-fall counter, the observation, the env wrapper, and PPO end to end.

The tiny training (``scripts/train_push_recovery.py --tiny``, its ``main``) runs in a worker process
pinned to one CPU core (MJX rollouts in a multi-threaded XLA:CPU process were seen to hang; see
:mod:`capjax.mjx.experiment`), started as soon as the module's first test runs, so that its
compilation (most of its time) overlaps the other tests. Those use small batches, float64 (conftest),
one engine compilation for all direct engine calls (``_engine``), and, for the wrapper, a free box
whose motion MuJoCo's C library recorded beforehand: an ``mjx.step`` costs half a minute of
compilation on CPU, and the humanoid's is compiled by the training already.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import capjax
from capjax import rl
from capjax.mjx import bridge
from capjax.rl import terms as T
from capjax.types import Config, Result, Status

REPO = Path(__file__).resolve().parents[1]
K = 8  # contact capacity everywhere (one engine compilation per batch shape)
# No C3.3 restarts (none of these states needs one): the engine compiles in half the time.
ENGINE = Config(max_reversals=0)

_WORKER = r"""
import sys
from capjax.mjx import experiment
experiment.pin_to_one_cpu(int(sys.argv[1]))
sys.path.insert(0, sys.argv[3])
from train_push_recovery import main
main(["--tiny", "--quiet", "--out", sys.argv[2]])
"""


def _start_worker(out: Path, cpu: int) -> subprocess.Popen:
  return subprocess.Popen([sys.executable, "-c", _WORKER, str(cpu), str(out), str(REPO / "scripts")],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _set_affinity(cpus) -> None:
  """Every thread of this process (XLA's pools included) on ``cpus``."""
  for tid in os.listdir("/proc/self/task"):
    try:
      os.sched_setaffinity(int(tid), cpus)
    except OSError:  # a thread that just ended
      pass


@pytest.fixture(scope="module", autouse=True)
def tiny_training(request, tmp_path_factory):
  """The tiny training's worker, started at the module's first test if the end-to-end test is selected.

  With two or more cores the worker gets the last one and this process the others until the module
  ends, so that the two compile side by side instead of taking turns on one core.
  """
  wanted = any(item.name == "test_tiny_training_end_to_end" and item.module is request.module
               for item in request.session.items)
  out = tmp_path_factory.mktemp("rl_tiny")
  have = hasattr(os, "sched_getaffinity") and os.path.isdir("/proc/self/task")
  cpus = sorted(os.sched_getaffinity(0)) if have else [0]
  split = wanted and len(cpus) >= 2
  state = {"out": out, "cpu": cpus[-1], "proc": _start_worker(out, cpus[-1]) if wanted else None}
  if split:
    _set_affinity(set(cpus[:-1]))
  try:
    yield state
  finally:
    if split:
      _set_affinity(set(cpus))
    proc = state["proc"]
    if proc is not None and proc.poll() is None:
      proc.kill()
      proc.communicate()


# --------------------------------------------------------------------------------------
# The terms on hand-made results.


def _result(status, margin, capturable=None):
  status = jnp.asarray(status, jnp.int32)
  margin = jnp.asarray(margin, jnp.float64)
  status, margin = jnp.broadcast_arrays(status, margin)
  if capturable is None:
    capturable = margin > 0
  z = jnp.zeros(margin.shape)
  z3 = jnp.zeros(margin.shape + (3,))
  zi = jnp.zeros(margin.shape, jnp.int32)
  return Result(capturable=jnp.broadcast_to(jnp.asarray(capturable), margin.shape), margin=margin, status=status,
                alpha_end=z, dalpha_end=z, final_com=z3, final_com_vel=z3, stop_time=z, s_min=z, s_max=z,
                n_pivots=zi, n_pieces=zi)


def _take(tree, *idx):
  # NumPy indexing: a jnp gather per leaf shape would cost a compilation each
  return jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], tree)


def _stack(trees):
  # NumPy stacking, then one transfer per leaf (jnp.stack compiles once per leaf shape)
  return jax.tree_util.tree_map(lambda *x: jnp.asarray(np.stack(x)), *trees)


def _engine(*args):
  """``capjax.capturability(*args, config=ENGINE)`` on NumPy copies of the inputs, one state at a time.

  jit compiles anew for every mix of committed (device) and uncommitted arrays among its arguments,
  and states that come from MJX data through the bridge arrive with several such mixes; NumPy
  inputs give every direct engine call here the same one, so they share one compilation.
  """
  return capjax.capturability(*jax.tree_util.tree_map(np.asarray, args), config=ENGINE)


MARGINS = [-1e6, -3.0, -0.25, -1e-9, 0.0, 1e-9, 1.0, 2.5, 1e3, 1e9, np.nan, np.inf, -np.inf]


def test_reward_bounded_and_finite_on_every_status_and_margin():
  cfg = T.TermsConfig(reward_scale=2.0)
  status, margin = np.meshgrid([int(s) for s in Status], MARGINS, indexing="ij")
  for capturable in (False, True):
    res = _result(status, margin, capturable)
    r = np.asarray(T.reward_from_result(res, cfg))
    assert np.all(np.isfinite(r)) and np.all(np.abs(r) <= 2.0), r
    obs = np.asarray(T.observation_from_result(res, cfg))
    assert obs.shape == status.shape + (T.OBS_SIZE,) and np.all(np.isfinite(obs))
    np.testing.assert_array_equal(obs[..., 1:].sum(-1), 1.0)
    np.testing.assert_array_equal(obs[..., 1:].argmax(-1), status - 1)
    np.testing.assert_allclose(obs[..., 0], r / 2.0)
  # the documented values
  r = lambda s, m, c=None: float(T.reward_from_result(_result(s, m, c), cfg))
  assert r(Status.C3_1, 1.0) == pytest.approx(2.0 * np.tanh(1.0))
  assert r(Status.C1, -0.25) == pytest.approx(2.0 * np.tanh(-1.0))
  assert r(Status.UNBOUNDED_DECELERATION, 1e3) == pytest.approx(2.0)  # the sentinel saturates
  assert r(Status.C3_1, 1e-9) == pytest.approx(0.0, abs=1e-8) == r(Status.C1, -1e-9)  # continuous through 0
  assert r(Status.ZERO_VELOCITY, 0.0, True) == 2.0 and r(Status.ZERO_VELOCITY, 0.0, False) == -2.0
  assert r(Status.INVALID_INPUT, 0.0) == -2.0 and r(Status.C3_1, np.nan) == -2.0 and r(Status.C1, -np.inf) == -2.0
  assert r(Status.C3_3, 0.0) == 0.0 and r(Status.MAX_ITERATIONS, 0.0) == 0.0
  assert r(Status.NO_CONTACT, 0.0) == -2.0  # airborne: a fall risk, scored apart from bad input
  other = T.TermsConfig(invalid_score=-0.5, unknown_score=-0.25, no_contact_score=-0.75)
  assert float(T.reward_from_result(_result(Status.INVALID_INPUT, 0.0), other)) == -0.5
  assert float(T.reward_from_result(_result(Status.NO_CONTACT, 0.0), other)) == -0.75
  assert bool(T.warning_from_result(_result(Status.NO_CONTACT, 0.0), cfg))
  assert float(T.reward_from_result(_result(Status.C3_3, 0.0), other)) == -0.25
  with pytest.raises(ValueError):
    T.TermsConfig(fall_width=0.0)
  with pytest.raises(ValueError):
    T.TermsConfig(invalid_score=-2.0)


def test_reward_gradient_in_the_margin_never_nan():
  m = jnp.asarray(MARGINS)
  for status in (Status.C3_1, Status.C1, Status.INVALID_INPUT):
    g = jax.grad(lambda x: T.reward_from_result(_result(status, x)).sum())(m)
    assert np.all(np.isfinite(np.asarray(g))), (status, g)
  g = jax.grad(lambda x: T.reward_from_result(_result(Status.C1, x)).sum())(jnp.asarray([-0.1, -2.0]))
  np.testing.assert_allclose(g, (1 - np.tanh(np.array([-0.1, -2.0]) / 0.25) ** 2) / 0.25)


def test_termination_counter():
  """``patience`` consecutive warnings predict a fall; any other step resets the count."""
  cfg = T.TermsConfig(patience=3, threshold=0.0)
  # C1 warns, C3_1 with margin > 0 does not, INVALID warns, C3_3 (unknown) does not,
  # a resting state warns when not in static equilibrium, C3_2_2 (margin 0) warns at threshold 0
  seq = [(Status.C3_1, 1.0, True), (Status.C1, -0.1, False), (Status.C1, -0.2, False), (Status.C3_1, 0.5, True),
         (Status.C1, -0.1, False), (Status.INVALID_INPUT, 0.0, False), (Status.C3_2_2, 0.0, False),
         (Status.C1, -0.3, False), (Status.C3_3, 0.0, False), (Status.ZERO_VELOCITY, 0.0, False),
         (Status.ZERO_VELOCITY, 0.0, False), (Status.C1, np.nan, False), (Status.ZERO_VELOCITY, 0.0, True)]
  res = _result([s for s, _, _ in seq], [m for _, m, _ in seq], [c for _, _, c in seq])
  want_count = [0, 1, 2, 0, 1, 2, 3, 3, 0, 1, 2, 3, 0]

  @jax.jit
  def run(res):
    def body(carry, r):
      done, carry = T.termination_from_result(r, carry, cfg)
      return carry, (done, carry.count)

    return jax.lax.scan(body, T.init_carry(), res)[1]

  done, count = run(res)
  np.testing.assert_array_equal(count, want_count)
  np.testing.assert_array_equal(done, np.asarray(want_count) >= 3)
  # a positive threshold also warns on capturable states with little margin left
  near = T.TermsConfig(patience=1, threshold=0.5)
  d, _ = T.termination_from_result(_result([Status.C3_1] * 2, [0.4, 0.6], True), T.init_carry((2,)), near)
  np.testing.assert_array_equal(d, [True, False])
  # batched carries under jit and vmap, through terms_from_result
  batch = _result([Status.C1, Status.C1, Status.C3_1, Status.C3_1], [-0.1, -0.1, 1.0, 1.0])
  step = jax.jit(jax.vmap(lambda r, c: T.terms_from_result(r, c, cfg)))
  carry = T.init_carry((4,))
  for _ in range(3):
    terms = step(batch, carry)
    carry = terms.carry
  np.testing.assert_array_equal(terms.predicted_fall, [True, True, False, False])
  np.testing.assert_array_equal(terms.carry.count, [3, 3, 0, 0])


def test_terms_on_engine_results_random_invalid_extreme():
  """Engine results of random stances, extreme speeds, NaN states and no contact: bounded, finite terms."""
  # two flat feet (4 corners each) with random placement, CoM and velocity; built in NumPy (the
  # scenario generator would cost a compilation of its own)
  rng = np.random.default_rng(3)
  n = 24
  corners = np.array([[sx * 0.1, sy * 0.05, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
  feet = rng.uniform([-0.1, 0.1, 0.0], [0.1, 0.2, 0.0], (n, 2, 3)) * np.array([1, 1, 0])
  feet[:, 1, 1] *= -1
  points = (feet[:, :, None, :] + corners).reshape(n, 8, 3)
  com = points.mean(1) + rng.uniform([-0.05, -0.05, 0.7], [0.05, 0.05, 0.9], (n, 3))
  vel = rng.normal(0.0, 0.5, (n, 3))
  vel[:4] *= 1e3  # far beyond anything capturable
  vel[4:6] = 0.0  # at rest: ZERO_VELOCITY
  com[6, 0] = np.nan
  mask = np.ones((n, 8), bool)
  mask[7] = False  # no active contact
  contacts = capjax.make_contacts(points, np.broadcast_to([0.0, 0.0, 1.0], points.shape), 0.5, mask)
  # one state at a time: batch shape (), the compilation every direct engine call here shares
  res = _stack([_engine(com[i], vel[i], _take(contacts, i), 58.0) for i in range(n)])
  status = np.asarray(res.status)
  assert status[6] == Status.INVALID_INPUT and status[7] == Status.NO_CONTACT
  assert np.all(status[4:6] == Status.ZERO_VELOCITY)
  terms = T.terms_from_result(res)
  for x in (terms.score, terms.reward, terms.observation):
    assert np.all(np.isfinite(np.asarray(x)))
  assert np.all(np.abs(np.asarray(terms.reward)) <= 1.0)
  assert terms.observation.shape == (n, T.OBS_SIZE)
  np.testing.assert_array_equal(np.asarray(terms.score)[[6, 7]], -1.0)
  assert np.all(np.asarray(terms.score)[:4] < -0.99)  # thousands of m/s left: saturated
  assert np.all(np.asarray(terms.warn)[[0, 1, 2, 3, 6, 7]])


@pytest.fixture(scope="module")
def humanoid():
  """The flat scene's MJX model and two MJX data at keyframe 0, on the ground and lifted 1 m (no contact)."""
  m = capjax.mjx.load_scene("flat")
  datas = []
  for lift in (0.0, 1.0):
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.qpos[2] += lift
    mujoco.mj_forward(m, d)
    datas.append(mjx.put_data(m, d))
  return m, mjx.put_model(m), _stack(datas)


def test_reward_gradient_wrt_qvel_on_the_humanoid(humanoid):
  """jax.grad of the reward through the MJX velocities and the engine: finite on the ground and in the air."""
  m, mx, data = humanoid
  cfg = T.TermsConfig(max_contacts=K, engine=ENGINE)
  basis = capjax.mjx.rollout.push_basis(m)
  qvel = jnp.asarray(0.8 * basis.null[:, 0] / np.linalg.norm(basis.com_jac @ basis.null[:, 0]))

  def f(qv, d):
    d = mjx.com_vel(mx, d.replace(qvel=qv))
    res = T.evaluate(mx, d, cfg)  # T.reward's engine call, with the status kept
    return T.reward_from_result(res, cfg), (res.status, d)

  grad = jax.jit(jax.value_and_grad(f, has_aux=True))
  out = [grad(qvel, _take(data, i)) for i in range(2)]
  r, status, g = (np.stack([np.asarray(x) for x in xs]) for xs in zip(*[(o[0][0], o[0][1][0], o[1]) for o in out]))
  assert status[1] == Status.NO_CONTACT and r[1] == -1.0  # no contact
  assert status[0] in (Status.C1, Status.C3_1), status
  assert np.all(np.isfinite(g)) and np.all(np.isfinite(r))
  np.testing.assert_array_equal(g[1], 0.0)
  assert np.abs(g[0]).max() > 0  # the margin moves with the push
  # and the terms from MJX data equal the engine's on the bridge's state
  # the value is the bounded score of the engine's margin on the bridge's state
  d = out[0][0][1][1]  # the pushed data on the ground
  res = _engine(bridge.centroidal_state(mx, d, max_contacts=K))
  assert res.status == status[0]
  width = cfg.capturable_width if res.margin >= 0 else cfg.fall_width
  np.testing.assert_allclose(r[0], np.tanh(res.margin / width), rtol=1e-12)


def test_push_recovery_reset_matches_mujoco():
  """The env's cheap reset (keyframe data and mjx.com_vel) against MuJoCo's mj_forward of the same push."""
  env = rl.PushRecoveryEnv(push_range=(0.5, 1.0))
  s = jax.jit(env.reset)(jax.random.PRNGKey(5))
  qvel = np.asarray(s.data.qvel)
  np.testing.assert_allclose(qvel, env.sample_push(jax.random.PRNGKey(5)))
  d = mujoco.MjData(env.model)
  mujoco.mj_resetDataKeyframe(env.model, d, 0)
  d.qvel[:] = qvel
  mujoco.mj_forward(env.model, d)
  np.testing.assert_allclose(s.data.cvel, d.cvel, atol=1e-12)
  np.testing.assert_allclose(s.data.cdof_dot, d.cdof_dot, atol=1e-12)
  np.testing.assert_allclose(s.data.qpos, env.model.key_qpos[0])
  state = bridge.centroidal_state(env.mjx_model, s.data, max_contacts=K)
  basis = capjax.mjx.rollout.push_basis(env.model)
  np.testing.assert_allclose(state.com_vel, basis.com_jac @ qvel, atol=1e-12)
  assert 0.5 - 1e-9 <= float(s.info["push_speed"]) <= 1.0 + 1e-9
  np.testing.assert_allclose(s.info["push_speed"], np.linalg.norm(basis.com_jac @ qvel))
  assert int(state.contacts.mask.sum()) == capjax.mjx.EXPECTED_CONTACTS["flat"]
  assert s.obs.shape == (env.observation_size,) == (71,) and env.action_size == 30
  assert float(s.metrics["slide"]) < 1e-9 and float(s.metrics["fell"]) == 0.0 and float(s.done) == 0.0


# --------------------------------------------------------------------------------------
# The wrapper on a small free-floating env.

_BOX = """
<mujoco>
  <option timestep="0.005"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1" friction="0.8"/>
    <body name="box" pos="0 0 0.05">
      <freejoint/>
      <geom type="box" size="0.15 0.1 0.05" mass="2" friction="0.8"/>
    </body>
  </worldbody>
</mujoco>
"""


class BoxEnv:
  """A free box on the floor: the smallest env of the interface with a free-floating base.

  Its motion was simulated beforehand by MuJoCo's C library (``n_steps`` steps of 2 physics
  steps, from 3 starts), so that the wrapper's test compiles no ``mjx.step`` (half a minute on
  CPU; the humanoid's runs in the tiny training). ``reset(rng)``: ``rng[0]`` picks the start: 0 at
  rest on the floor, 1 in the air (falling, no contact), 2 sliding at 3 m/s (its pyramidal
  friction cones make it hop off the floor). ``step``: the next recorded data; actions are ignored.
  """

  def __init__(self, n_steps=3):
    self.model = mujoco.MjModel.from_xml_string(_BOX)
    self.mjx_model = mjx.put_model(self.model)
    self.observation_size, self.action_size = 11, 3
    runs = []
    for lift, speed in ((0.0, 0.0), (1.0, 0.0), (0.0, 3.0)):
      d = mujoco.MjData(self.model)
      d.qpos[2] += lift
      d.qvel[0] = speed
      mujoco.mj_forward(self.model, d)
      frames = [mjx.put_data(self.model, d)]
      for _ in range(n_steps):
        mujoco.mj_step(self.model, d, 2)
        mujoco.mj_forward(self.model, d)
        frames.append(mjx.put_data(self.model, d))
      runs.append(jax.tree_util.tree_map(lambda *x: np.stack(x), *frames))
    self._frames = _stack(runs)  # (start, step, ...)

  def _state(self, kind, steps, reward):
    d = jax.tree_util.tree_map(lambda x: x[kind, steps], self._frames)
    dt = d.qpos.dtype
    trunc = (steps >= 50).astype(dt)
    return rl.State(data=d, obs=self._obs(d), reward=jnp.asarray(reward, dt), done=trunc,
                    metrics={"height": d.qpos[2]}, info={"kind": kind, "steps": steps, "truncation": trunc})

  def reset(self, rng):
    return self._state(rng[0].astype(jnp.int32), jnp.zeros((), jnp.int32), 0.0)

  def _obs(self, d):
    return jnp.concatenate([d.qpos[2:], d.qvel])

  def step(self, state, action):
    return self._state(state.info["kind"], state.info["steps"] + 1, 1.0)


def _engine_one_by_one(mx, datas, n):
  """The engine on each of ``n`` data (leading dim) through the bridge, one state at a time.

  Batch shape () like every other direct engine call here, so they share one compilation.
  """
  res = [_engine(bridge.centroidal_state(mx, _take(datas, i), max_contacts=K)) for i in range(n)]
  return jax.tree_util.tree_map(lambda *x: np.stack(x), *res)


def test_wrapper_reset_and_step_under_jit_and_vmap():
  n_steps = 3
  base = BoxEnv(n_steps)
  cfg = T.TermsConfig(max_contacts=K, patience=2, reward_scale=0.5, engine=ENGINE)
  env = rl.CapturabilityWrapper(base, cfg)
  assert env.observation_size == base.observation_size + T.OBS_SIZE and env.action_size == 3
  assert env.model is base.model  # other attributes come from the wrapped env
  keys = jnp.stack([jnp.array([k, 0], jnp.uint32) for k in (0, 1, 2)])

  @jax.jit
  def run(keys):
    s0 = jax.vmap(env.reset)(keys)
    body = lambda s, _: (lambda s: (s, s))(jax.vmap(env.step)(s, jnp.zeros((3, 3))))
    return s0, jax.lax.scan(body, s0, None, length=n_steps)[1]

  s0, ss = run(keys)
  metric_keys = {"capjax_margin", "capjax_score", "capjax_reward", "capjax_capturable", "capjax_warn",
                 "capjax_predicted_fall", "capjax_invalid", "capjax_airborne", "height"}
  assert s0.obs.shape == (3, env.observation_size) and ss.obs.shape == (n_steps, 3, env.observation_size)
  assert set(s0.metrics) == set(ss.metrics) == metric_keys
  # the starts: at rest capturable; in the air no contact (NO_CONTACT); sliding at 3 m/s it cannot
  # stop over its 30 cm sole. The reset counts its state's warning.
  np.testing.assert_array_equal(s0.metrics["capjax_capturable"], [1.0, 0.0, 0.0])
  np.testing.assert_array_equal(s0.metrics["capjax_airborne"], [0.0, 1.0, 0.0])
  np.testing.assert_array_equal(s0.metrics["capjax_invalid"], [0.0, 0.0, 0.0])
  assert float(s0.metrics["capjax_margin"][2]) < 0
  np.testing.assert_array_equal(s0.info["capjax"].count, [0, 1, 1])
  np.testing.assert_array_equal(s0.done, 0.0)
  np.testing.assert_array_equal(s0.reward, 0.0)
  # each step: one engine call on the env's new data, and the three terms from it
  flat = lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:])
  res = _engine_one_by_one(base.mjx_model, jax.tree_util.tree_map(flat, ss.data), 3 * n_steps)
  np.testing.assert_allclose(flat(ss.metrics["capjax_margin"]), res.margin, rtol=1e-12, atol=1e-12)
  r = np.asarray(T.reward_from_result(res, cfg))
  np.testing.assert_allclose(flat(ss.reward), 1.0 + r, rtol=1e-12)
  np.testing.assert_allclose(flat(ss.metrics["capjax_reward"]), r, rtol=1e-12)
  np.testing.assert_allclose(flat(ss.obs)[:, base.observation_size:], T.observation_from_result(res, cfg), rtol=1e-12)
  np.testing.assert_allclose(ss.obs[..., :base.observation_size], jax.vmap(jax.vmap(base._obs))(ss.data))
  assert np.all(np.abs(np.asarray(ss.reward) - 1.0) <= 0.5)
  # with patience 2 the box in the air and the hopping one are predicted to fall at the first
  # step (truncation, none here, would be cleared there); the one at rest never is
  status = res.status.reshape(n_steps, 3)
  assert np.all(np.isin(status[:, 0], [Status.UNBOUNDED_DECELERATION, Status.C3_1, Status.ZERO_VELOCITY]))
  assert np.all(status[:, 1] == Status.NO_CONTACT)
  np.testing.assert_array_equal(ss.metrics["capjax_invalid"], status == Status.INVALID_INPUT)
  np.testing.assert_array_equal(ss.metrics["capjax_airborne"], status == Status.NO_CONTACT)
  np.testing.assert_array_equal(ss.metrics["capjax_capturable"], [[1.0, 0.0, 0.0]] * n_steps)
  np.testing.assert_array_equal(ss.done, [[0, 1, 1]] * n_steps)
  np.testing.assert_array_equal(ss.metrics["capjax_predicted_fall"], [[0, 1, 1]] * n_steps)
  np.testing.assert_array_equal(ss.info["capjax"].count, [[0, 2, 2]] * n_steps)
  np.testing.assert_array_equal(ss.info["truncation"], 0.0)
  # the terms of (mjx_model, mjx_data) one by one, outside jit
  d, carry = _take(ss.data, 0, 2), T.FallCarry(count=jnp.asarray(s0.info["capjax"].count[2]))
  np.testing.assert_allclose(T.reward(base.mjx_model, d, cfg), ss.metrics["capjax_reward"][0, 2], rtol=1e-12)
  np.testing.assert_allclose(T.observation(base.mjx_model, d, cfg), ss.obs[0, 2, base.observation_size:])
  fall, carry = T.termination(base.mjx_model, d, carry, cfg)
  assert bool(fall) and int(carry.count) == 2
  # and the wrapper's terms can be switched off one by one
  quiet = rl.CapturabilityWrapper(base, cfg, reward=False, terminate=False, observe=False)
  q = quiet.step(quiet.reset(keys[1]), jnp.zeros(3))
  assert q.obs.shape == (base.observation_size,) and quiet.observation_size == base.observation_size
  np.testing.assert_allclose(q.obs, ss.obs[0, 1, :base.observation_size], rtol=1e-12)
  assert float(q.reward) == 1.0 and float(q.done) == 0.0
  assert float(q.metrics["capjax_airborne"]) == 1.0 and float(q.metrics["capjax_predicted_fall"]) == 1.0
  assert float(q.metrics["capjax_reward"]) == -0.5  # reported, not added


def test_wrapper_needs_a_free_floating_base():
  class Fixed:
    mjx_model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint type='hinge'/><geom size='0.1'/></body></worldbody></mujoco>")

  with pytest.raises(ValueError, match="free joint"):
    rl.CapturabilityWrapper(Fixed())


# --------------------------------------------------------------------------------------
# PPO pieces and the tiny training.


def test_gae_matches_a_python_loop():
  rng = np.random.default_rng(0)
  t, n = 7, 3
  r, v, vn = rng.normal(size=(3, t, n))
  done = (rng.random((t, n)) < 0.3).astype(float)
  term = done * (rng.random((t, n)) < 0.5)
  adv, ret = rl.ppo.gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(vn), jnp.asarray(term), jnp.asarray(done),
                        0.9, 0.8)
  want = np.zeros((t, n))
  acc = np.zeros(n)
  for i in reversed(range(t)):
    acc = r[i] + 0.9 * (1 - term[i]) * vn[i] - v[i] + 0.9 * 0.8 * (1 - done[i]) * acc
    want[i] = acc
  np.testing.assert_allclose(adv, want, rtol=1e-12)
  np.testing.assert_allclose(ret, want + v, rtol=1e-12)
  norm = rl.ppo.update_normalizer(rl.ppo.update_normalizer(rl.ppo.init_normalizer(2), jnp.asarray(r[:3, :2])),
                                  jnp.asarray(r[3:, :2]))
  np.testing.assert_allclose(norm.mean, r[:, :2].mean(0), rtol=1e-12)
  np.testing.assert_allclose(norm.var, r[:, :2].var(0), rtol=1e-12)


def _wait(proc, timeout):
  try:
    out, _ = proc.communicate(timeout=timeout)
    return proc.returncode, out
  except subprocess.TimeoutExpired:
    proc.kill()
    out, _ = proc.communicate()
    return None, out


def test_tiny_training_end_to_end(tiny_training):
  """``train_push_recovery.main(['--tiny', ...])``: both trainings, the fixed test pushes, the summary files."""
  out = tiny_training["out"]
  code, log = _wait(tiny_training["proc"], 420)
  if code is None or code < 0:  # an XLA:CPU hang (see the module doc) or crash: once more
    code, log = _wait(_start_worker(out, tiny_training["cpu"]), 420)
  assert code == 0, log[-3000:]
  summary = json.loads((out / "summary.json").read_text())
  assert (out / "summary.md").read_text().startswith("# Push recovery by PPO")
  s = summary["settings"]
  assert s["tiny"] and s["env_steps"] == s["iterations"] * s["num_envs"] * s["unroll"]
  runs = {r["variant"]: r for r in summary["runs"]}
  assert set(runs) == {"height_only", "capjax"}
  assert runs["capjax"]["observation_size"] == runs["height_only"]["observation_size"] + T.OBS_SIZE
  # the same fixed pushes for both policies and the PD controller alone
  assert runs["capjax"]["test_push_speed"] == runs["height_only"]["test_push_speed"]
  assert len(runs["capjax"]["test_push_speed"]) == s["n_test"] == summary["pd_only"]["n"]
  for r in list(runs.values()) + [summary["pd_only"]]:
    e = r.get("test", r)
    assert 0.0 <= e["fall_rate"] <= 1.0 and e["falls"] == round(e["fall_rate"] * e["n"])
  last = runs["capjax"]["last_iteration"]
  for k in ("capjax_margin", "capjax_reward", "capjax_score", "capjax_predicted_fall"):
    assert np.isfinite(last[k]), k
  assert abs(last["capjax_reward"]) <= 0.5 + 1e-6  # --capjax-reward-scale 0.5
  assert "capjax_margin" not in runs["height_only"]["last_iteration"]
  assert summary["device_kind"] and set(summary["mean_fall_rate"]) == {"height_only", "capjax"}
