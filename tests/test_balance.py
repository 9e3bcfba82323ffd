"""The balance controller (App. D): dynamics terms vs MuJoCo's C API, its QP vs Clarabel, short trials."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import scipy.linalg
from mujoco import mjx

from capjax.balance import active_set
from capjax.balance import controller as ctl
from capjax.balance import qp as qp_lib
from capjax.balance import simulate as sim
from capjax.mjx.scenes import load_scene

pytest.importorskip("clarabel")
from capjax.reference.qp import reference_qp  # noqa: E402

PAD = 24  # the batch of every dynamics-terms call (see the fixture)
CORNERS = np.array([[sx * 0.1, sy * 0.07, -0.105] for sx in (1, -1) for sy in (1, -1)])


@pytest.fixture(scope="module")
def flat():
  m = load_scene("flat")
  bodies = [m.body("r_foot").id] * 4 + [m.body("l_foot").id] * 4
  robot = ctl.make_robot(m, bodies, np.concatenate([CORNERS, CORNERS]), np.tile([0.0, 0.0, 1.0], (8, 1)))
  mx = mjx.put_model(m)
  d = mujoco.MjData(m)
  mujoco.mj_resetDataKeyframe(m, d, 0)
  batched = jax.jit(jax.vmap(lambda q, v: ctl.dynamics_terms(mx, mjx.make_data(mx), robot, q, v)))

  def terms(q, v):
    # One batch size for every call (the tests ask for 1 to 24 states): each new
    # size compiled MJX's dynamics again.
    n = q.shape[0]
    assert n <= PAD, n
    pad = lambda x: jnp.concatenate([x, jnp.broadcast_to(x[:1], (PAD - n,) + x.shape[1:])])
    return jax.tree_util.tree_map(lambda x: x[:n], batched(pad(q), pad(v)))
  return m, mx, robot, d.qpos.copy(), terms


@pytest.fixture(scope="module")
def short_trials(flat):
  """Settings of 0.15 s trials and their program, shared by the tests of the trial queue (each program
  compiles MJX's step and the QP once per batch size, for every test that makes its own)."""
  s = sim.Settings(max_time=0.15, chunk=25)
  return s, sim.make_program(flat[0], flat[2], s)


#: A batch of QPs solved with the default settings but a larger step budget (jitted once: eagerly, its ops
#: compiled one by one). The budget is not what these tests check: compiled with XLA:CPU's optimizer off (the
#: suite's default, tests/conftest.py), one of the 8 QPs of one variant in test_controller_qp_matches_clarabel
#: reached the default 4000 steps unsolved (2026-12-22; all 24 solved at XLA's default level).
_solve = jax.jit(jax.vmap(lambda *a: qp_lib.solve_qp(*a, settings=qp_lib.QPSettings(max_steps=20000))))
# Tight: where the polish fails (1 in 3 with the zero-angular-momentum rows),
# ADMM's default 1e-3 leaves the cost 1e-3 off.
_TIGHT = qp_lib.QPSettings(eps_abs=1e-6, eps_rel=1e-6, max_steps=20000)
_solve_tight = jax.jit(jax.vmap(lambda *a: qp_lib.solve_qp(*a, settings=_TIGHT)))


def _states(m, q0, terms, n, seed, posture=0.05, speed=1.0):
  """Random states near the keyframe: joints perturbed, velocities with the contact points at rest."""
  rng = np.random.default_rng(seed)
  Q = np.repeat(q0[None], n, 0)
  Q[:, 7:] += rng.uniform(-posture, posture, (n, m.nv - 6))
  Q[:, 7:] = np.clip(Q[:, 7:], m.jnt_range[1:, 0] + 0.05, m.jnt_range[1:, 1] - 0.05)
  J = np.asarray(terms(jnp.asarray(Q), jnp.zeros((n, m.nv))).J)
  V = []
  for i in range(n):
    N = scipy.linalg.null_space(J[i])
    V.append(N @ rng.normal(size=N.shape[1]))
  V = np.stack(V)
  V *= speed * rng.uniform(0.1, 1.0, (n, 1)) / np.linalg.norm(V, axis=1, keepdims=True)
  return Q, V


def test_dynamics_terms_match_mujoco(flat):
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 6, seed=0)
  T = terms(jnp.asarray(Q), jnp.asarray(V))
  d = mujoco.MjData(m)
  for i in range(Q.shape[0]):
    d.qpos[:], d.qvel[:] = Q[i], V[i]
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    np.testing.assert_allclose(np.asarray(T.M[i]), M, atol=1e-9)
    np.testing.assert_allclose(np.asarray(T.h[i]), d.qfrc_bias, atol=1e-8)
    for k, (b, p) in enumerate(zip(robot.contact_body, np.asarray(T.points[i]))):
      jp = np.zeros((3, m.nv))
      mujoco.mj_jac(m, d, jp, None, p, int(b))
      np.testing.assert_allclose(np.asarray(T.J[i, 3 * k:3 * k + 3]), jp, atol=1e-9)
      np.testing.assert_allclose(p, d.xpos[b] + d.xmat[b].reshape(3, 3) @ robot.contact_local[k], atol=1e-12)
    np.testing.assert_allclose(np.asarray(T.com[i]), d.subtree_com[robot.root], atol=1e-12)
    # dJ v against a central difference of J v along the zero-acceleration motion
    eps = 1e-6
    jv = []
    for e in (eps, -eps):
      q = Q[i].copy()
      mujoco.mj_integratePos(m, q, V[i], e)
      jv.append(np.asarray(terms(jnp.asarray(q[None]), jnp.asarray(V[i][None])).J[0]) @ V[i])
    np.testing.assert_allclose(np.asarray(T.dJv[i]), (jv[0] - jv[1]) / (2 * eps), atol=1e-6)
    # the CoM velocity is the base rows' momentum over the mass; check it by a difference of the CoM
    q = Q[i].copy()
    mujoco.mj_integratePos(m, q, V[i], eps)
    d2 = mujoco.MjData(m)
    d2.qpos[:] = q
    mujoco.mj_forward(m, d2)
    np.testing.assert_allclose(np.asarray(T.com_vel[i]), (d2.subtree_com[robot.root] - d.subtree_com[robot.root]) / eps,
                               atol=1e-5)


@pytest.mark.parametrize("scene", ["flat", "tilted", "wall_hand", "two_hands"])
def test_the_robot_mass_is_its_own_bodies_not_the_scene(scene):
  # The walls and blocks of the scenes weigh up to 256 kg: counted in, they made
  # the CoM task's velocity and acceleration wrong by up to 5.4x (trials that
  # never settled).
  from capjax.balance.experiment import robot_for
  m = load_scene(scene)
  robot = robot_for(m, scene)
  own = np.asarray(m.body_rootid) == robot.root
  assert robot.mass == pytest.approx(float(np.sum(m.body_mass[own])), rel=1e-12)
  assert robot.mass == pytest.approx(float(np.sum(load_scene("flat").body_mass)), rel=1e-12)


def test_integrate_qpos_matches_mujoco(flat):
  m, _, _, q0, _ = flat
  rng = np.random.default_rng(1)
  for _ in range(5):
    v = rng.normal(size=m.nv)
    dt = rng.uniform(1e-4, 0.05)
    q = q0.copy()
    mujoco.mj_integratePos(m, q, v, dt)
    np.testing.assert_allclose(np.asarray(ctl.integrate_qpos(jnp.asarray(q0), jnp.asarray(v), dt)), q, atol=1e-12)


def test_acceleration_bounds_keep_joints_viable(flat):
  _, _, robot, _, _ = flat
  rng = np.random.default_rng(2)
  n = 2000
  q = rng.uniform(robot.q_min, robot.q_max, (n, robot.q_min.size))
  dq = rng.uniform(-1, 1, q.shape) * robot.dq_max
  dt = 1e-3
  lo, hi = map(np.asarray, ctl.acceleration_bounds(jnp.asarray(q), jnp.asarray(dq), robot, 10.0, dt))
  assert np.all(lo <= hi + 1e-9)
  for a in (lo, hi):
    v1 = dq + dt * a
    q1 = q + dt * v1
    assert np.all(np.abs(v1) <= robot.dq_max + 1e-9)
    # after the step the joint can still stop inside its range with 10 rad/s^2 (where it could before)
    ok = (dq <= np.sqrt(2 * 10 * (robot.q_max - q))) & (dq >= -np.sqrt(2 * 10 * (q - robot.q_min)))
    assert np.all((v1 <= np.sqrt(2 * 10 * np.maximum(robot.q_max - q1, 0)) + 1e-9)[ok])
    assert np.all((v1 >= -np.sqrt(2 * 10 * np.maximum(q1 - robot.q_min, 0)) - 1e-9)[ok])


def test_controller_qp_matches_clarabel(flat):
  m, mx, robot, q0, terms = flat
  n = 24
  Q, V = _states(m, q0, terms, n, seed=3, speed=2.0)
  T = terms(jnp.asarray(Q), jnp.asarray(V))
  ref = ctl.Reference(q_posture=jnp.asarray(Q[:, 7:] + 0.05), points0=T.points, com0=T.com,
                      line=jnp.tile(jnp.array([1.0, 0.0, 0.0]), (n, 1)))
  variants = [ctl.VARIANTS[i % 3] for i in range(n)]
  for variant in ctl.VARIANTS:
    idx = [i for i in range(n) if variants[i] == variant]
    take = lambda x: jax.tree_util.tree_map(lambda a: a[jnp.asarray(idx)], x)
    build = jax.jit(jax.vmap(lambda t, q, v, r: ctl.balance_qp(t, q, v, r, robot, variant, ctl.Gains(), 1e-3)))
    P, q, A, l, u = build(take(T), jnp.asarray(Q[idx]), jnp.asarray(V[idx]), take(ref))
    sol = _solve(P, q, A, l, u)
    assert np.all(np.asarray(sol.status) == qp_lib.QPStatus.SOLVED)
    exact = active_set.solve_batch(P, q, A, l, u, bounds=ctl.bound_layout(robot, m.nv))
    assert np.all(np.asarray(exact.status) == qp_lib.QPStatus.SOLVED)
    for j in range(len(idx)):
      args = [np.asarray(x[j]) for x in (P, q, A, l, u)]
      r = reference_qp(*args)
      assert r.status == "solved"
      # The active-set solve is exact: its cost within 1e-6 of Clarabel's, its constraints to 1e-6.
      xe = np.asarray(exact.x[j])
      assert abs(0.5 * xe @ args[0] @ xe + args[1] @ xe - r.cost) <= 1e-6 * (1.0 + abs(r.cost)), variant.name
      Axe = args[2] @ xe
      assert np.maximum(np.maximum(Axe - args[4], args[3] - Axe), 0.0).max() <= 1e-6 * (1.0 + np.abs(Axe).max())
      x = np.asarray(sol.x[j])
      cost = 0.5 * x @ args[0] @ x + args[1] @ x
      # The cost's constant part (w_com |g - ddc_des|^2 ...) is dropped: compare on a shifted scale.
      assert abs(cost - r.cost) <= 1e-4 * (1.0 + abs(r.cost)), (variant.name, cost, r.cost)
      Ax = args[2] @ x
      viol = np.maximum(np.maximum(Ax - args[4], args[3] - Ax), 0.0)
      assert viol.max() <= 2e-5 * (1.0 + np.abs(Ax).max()), (variant.name, viol.max())
      # the accelerations agree where the problem is well posed (joint rows, base rows)
      np.testing.assert_allclose(x[:m.nv], r.x[:m.nv], atol=5e-3 * (1 + np.abs(r.x[:m.nv]).max()))


def test_command_satisfies_the_dynamics(flat):
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 4, seed=4)
  T = terms(jnp.asarray(Q), jnp.asarray(V))
  ref = ctl.Reference(q_posture=jnp.asarray(Q[:, 7:]), points0=T.points, com0=T.com,
                      line=jnp.tile(jnp.array([1.0, 0.0, 0.0]), (4, 1)))
  cmd = jax.jit(jax.vmap(lambda t, q, v, r: ctl.control(t, q, v, r, robot)))(T, jnp.asarray(Q), jnp.asarray(V), ref)
  for i in range(4):
    f = np.asarray(cmd.forces[i]).reshape(-1)
    tau = np.asarray(cmd.tau[i])
    lhs = np.asarray(T.M[i]) @ np.asarray(cmd.dv[i]) + np.asarray(T.h[i])
    rhs = np.asarray(T.J[i]).T @ f + np.concatenate([np.zeros(6), tau])
    np.testing.assert_allclose(lhs, rhs, atol=1e-2)
    assert np.all(np.abs(tau) <= robot.tau_max + 1e-2)
    # forces inside the friction cones (the pyramid inscribed in mu = 0.5)
    F = np.asarray(cmd.forces[i])
    fn = F[:, 2]
    assert np.all(fn >= -1e-6) and np.all(np.abs(F[:, :2]).max(1) <= robot.mu / np.sqrt(2) * fn + 1e-3)


def test_small_push_recovers_and_a_weak_robot_falls(flat):
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 2, seed=5, speed=0.2)
  r = sim.run_trials(m, robot, Q, V, settings=sim.Settings(max_time=1.5, chunk=100))
  assert list(r.outcome) == [sim.Outcome.RECOVERED] * 2, r
  assert np.all(r.max_drift < 1e-3)
  # With 1% of its torque and its joints held still (velocity limits near 0,
  # so are the acceleration bounds) the robot cannot hold its own weight: the
  # QP is infeasible within a few steps. (With free joints it would just collapse, feasibly.)
  weak = robot._replace(tau_max=0.01 * robot.tau_max, dq_max=1e-3 * robot.dq_max)
  r = sim.run_trials(m, weak, Q, 0.0 * V, settings=sim.Settings(max_time=0.2, chunk=50))
  assert list(r.outcome) == [sim.Outcome.INFEASIBLE] * 2 and np.all(r.steps <= 5), r


def test_a_qp_left_unsolved_step_after_step_ends_the_trial(flat):
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 2, seed=6, speed=0.2)
  # A tolerance no ADMM block reaches and no polish: every step hits its budget.
  never = sim.Settings(max_time=0.2, chunk=20, max_unsolved=3, qp_stages=((25, 1.0),), qp_solver="admm",
                       qp=qp_lib.QPSettings(eps_abs=1e-16, eps_rel=1e-16, polish=False))
  r = sim.run_trials(m, robot, Q, V, settings=never)
  assert list(r.outcome) == [sim.Outcome.UNSOLVED] * 2 and list(r.steps) == [3, 3], r


def test_a_paused_run_resumes_to_the_uninterrupted_result(flat, short_trials, tmp_path):
  # pause_after=0: every call runs one chunk, saves its state and raises; the last call finishes.
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 5, seed=7, speed=1.5)
  s, program = short_trials
  run = lambda V=V, **kw: sim.best_of_variants(m, robot, Q, V, settings=s, slots=4, program=program, **kw)
  one = run()
  ck = tmp_path / "part.checkpoint.npz"
  pauses = 0
  while True:
    try:
      got = run(checkpoint=ck, pause_after=0.0)
      break
    except sim.Paused as e:
      pauses += 1
      assert ck.exists() and e.checkpoint == ck and 0 <= e.ended < e.total
      assert pauses < 50
  assert pauses >= 3 and not ck.exists()  # 4 chunks per variant at least; the finished run removes it
  np.testing.assert_array_equal(got.outcome, one.outcome)
  np.testing.assert_array_equal(got.solved_by, one.solved_by)
  for (ia, a), (ib, b) in zip(got.per_variant, one.per_variant):
    np.testing.assert_array_equal(ia, ib)
    np.testing.assert_array_equal(a.steps, b.steps)
    np.testing.assert_array_equal(a.qp_iterations, b.qp_iterations)
    np.testing.assert_array_equal(a.max_drift, b.max_drift)
  # A checkpoint resumes only its own run.
  with pytest.raises(sim.Paused):
    run(checkpoint=ck, pause_after=0.0)
  with pytest.raises(ValueError, match="another run"):
    run(V=0.5 * V, checkpoint=ck, pause_after=0.0)


def test_queued_trials_match_one_batch(flat, short_trials):
  # 6 states through 4 lanes: two wait for a lane; failed ones come back with the next variant.
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 6, seed=7, speed=1.5)
  s, program = short_trials
  one = sim.best_of_variants(m, robot, Q, V, settings=s, program=program)
  queued = sim.best_of_variants(m, robot, Q, V, settings=s, slots=4, program=program)
  np.testing.assert_array_equal(queued.outcome, one.outcome)
  np.testing.assert_array_equal(queued.solved_by, one.solved_by)
  assert [idx.tolist() for idx, _ in queued.per_variant] == [idx.tolist() for idx, _ in one.per_variant]
  for (_, a), (_, b) in zip(queued.per_variant, one.per_variant):
    np.testing.assert_array_equal(a.steps, b.steps)
    np.testing.assert_allclose(a.max_drift, b.max_drift, rtol=1e-6, atol=1e-9)
  # the first variant ran on every state; a later one only where all before it failed
  assert one.per_variant[0][0].tolist() == list(range(6))
  for j in range(1, len(one.per_variant)):
    assert set(one.per_variant[j][0]) <= set(np.nonzero(one.solved_by < 0)[0]) | set(np.nonzero(one.solved_by >= j)[0])


# --- the analysis variants (Sec. V-D) ---------------------------------------------------------------------------


def test_centroidal_angular_momentum_matches_mujoco(flat):
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 5, seed=8, posture=0.3, speed=2.0)
  Q[:, 3:7] = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])  # a tilted base
  V += np.random.default_rng(9).normal(size=V.shape)  # any velocity, not only contact-preserving ones
  T = terms(jnp.asarray(Q), jnp.asarray(V))
  d = mujoco.MjData(m)
  for i in range(Q.shape[0]):
    d.qpos[:], d.qvel[:] = Q[i], V[i]
    mujoco.mj_forward(m, d)
    mujoco.mj_subtreeVel(m, d)
    L = ctl.centroidal_angular_momentum(T.M[i], jnp.asarray(Q[i]), jnp.asarray(V[i]), T.com[i])
    np.testing.assert_allclose(np.asarray(L), d.subtree_angmom[robot.root], rtol=1e-9, atol=1e-9)


def test_zero_angular_momentum_velocity_keeps_the_com_velocity_and_the_contacts(flat):
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 6, seed=10, posture=0.3, speed=2.0)
  T = terms(jnp.asarray(Q), jnp.asarray(V))
  V0 = jax.vmap(lambda t, q, v: ctl.zero_angular_momentum_velocity(t, q, v, robot))(T, jnp.asarray(Q), jnp.asarray(V))
  T0 = terms(jnp.asarray(Q), V0)
  L = jax.vmap(lambda t, q, v: ctl.centroidal_angular_momentum(t.M, q, v, t.com))(T0, jnp.asarray(Q), V0)
  L_before = jax.vmap(lambda t, q, v: ctl.centroidal_angular_momentum(t.M, q, v, t.com))(
      T, jnp.asarray(Q), jnp.asarray(V))
  assert np.abs(np.asarray(L_before)).max() > 1.0  # the test has something to remove
  np.testing.assert_allclose(np.asarray(L), 0.0, atol=1e-9)
  np.testing.assert_allclose(np.asarray(T0.com_vel), np.asarray(T.com_vel), atol=1e-12)
  np.testing.assert_allclose(np.einsum("bij,bj->bi", np.asarray(T0.J), np.asarray(V0)), 0.0, atol=1e-9)


@pytest.fixture(scope="module")
def analysis_build(flat):
  """The QPs of a batch of states with the centroidal rows, the variant as data (one compilation for all)."""
  robot = flat[2]
  return jax.jit(jax.vmap(lambda t, q, v, r, p: ctl.balance_qp(t, q, v, r, robot, p, ctl.Gains(), 1e-3, True)))


def _analysis_qps(flat, build, n, seed, variant):
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, n, seed=seed, speed=2.0)
  T = terms(jnp.asarray(Q), jnp.asarray(V))
  line = T.com_vel / jnp.linalg.norm(T.com_vel, axis=-1, keepdims=True)
  ref = ctl.Reference(q_posture=jnp.asarray(Q[:, 7:] + 0.05), points0=T.points, com0=T.com, line=line)
  params = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,)), variant.params())
  return T, build(T, jnp.asarray(Q), jnp.asarray(V), ref, params), line


@pytest.mark.parametrize("variant", ctl.ANALYSIS_VARIANTS, ids=lambda v: v.name)
def test_analysis_variant_qps_match_clarabel_and_hold_their_constraints(flat, analysis_build, variant):
  m, mx, robot, q0, terms = flat
  n = 6
  T, (P, q, A, l, u), line = _analysis_qps(flat, analysis_build, n, 11, variant)
  sol = _solve_tight(P, q, A, l, u)
  assert np.all(np.asarray(sol.status) == qp_lib.QPStatus.SOLVED), variant.name
  cmd = jax.vmap(lambda t, s: ctl.command(t, s, robot))(T, sol)
  for j in range(n):
    args = [np.asarray(x[j]) for x in (P, q, A, l, u)]
    r = reference_qp(*args, free_above=1e5)
    assert r.status == "solved"
    x = np.asarray(sol.x[j])
    assert abs(0.5 * x @ args[0] @ x + args[1] @ x - r.cost) <= 1e-4 * (1.0 + abs(r.cost)), variant.name
    F = np.asarray(cmd.forces[j])
    c = np.asarray(T.com[j])
    L_rate = np.cross(np.asarray(T.points[j]) - c, F).sum(0)
    ddc = robot.gravity + F.sum(0) / robot.mass
    across = ddc - (ddc @ np.asarray(line[j])) * np.asarray(line[j])
    if variant.zero_angular_momentum:
      assert np.abs(L_rate).max() <= 1e-3 * robot.mass, L_rate
    if variant.straight_path:
      assert np.abs(across).max() <= 1e-4, across
    tau = np.asarray(cmd.tau[j])
    if variant.torque_limits:
      assert np.all(np.abs(tau) <= robot.tau_max + 1e-2)
  # the switched-on rows bind: without them, the same states rotate and accelerate across the line
  if variant.needs_centroidal_rows:
    _, (P, q, A, l, u), _ = _analysis_qps(flat, analysis_build, n, 11, ctl.ANALYSIS_VARIANTS[0])
    sol = _solve(P, q, A, l, u)
    F = np.asarray(jax.vmap(lambda t, s: ctl.command(t, s, robot))(T, sol).forces)
    L_rate = np.cross(np.asarray(T.points) - np.asarray(T.com)[:, None], F).sum(1)
    ddc = robot.gravity + F.sum(1) / robot.mass
    across = ddc - np.sum(ddc * np.asarray(line), -1, keepdims=True) * np.asarray(line)
    assert (np.abs(L_rate).max() if variant.zero_angular_momentum else np.abs(across).max()) > 1e-2


def test_switched_off_limits_make_a_weak_robot_feasible(flat):
  # The weak robot of test_small_push_recovers_and_a_weak_robot_falls, at
  # rest: its QP is infeasible with torque limits, feasible without them.
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 1, seed=5, speed=0.2)
  weak = robot._replace(tau_max=0.01 * robot.tau_max, dq_max=1e-3 * robot.dq_max)
  T = jax.tree_util.tree_map(lambda x: x[0], terms(jnp.asarray(Q), jnp.zeros_like(jnp.asarray(V))))
  ref = ctl.Reference(q_posture=jnp.asarray(Q[0, 7:]), points0=T.points, com0=T.com, line=jnp.array([1.0, 0.0, 0.0]))
  variants = [ctl.ANALYSIS_VARIANTS[0], ctl.ANALYSIS_VARIANTS[1], ctl.ANALYSIS_VARIANTS[5]]  # standard, no tau, none
  params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[v.params() for v in variants])
  solve = jax.vmap(lambda p: qp_lib.solve_qp(*ctl.balance_qp(T, jnp.asarray(Q[0]), jnp.zeros(m.nv), ref, weak, p,
                                                             ctl.Gains(), 1e-3), settings=qp_lib.QPSettings(max_steps=4000)))
  status = np.asarray(solve(params).status).tolist()
  assert status == [qp_lib.QPStatus.PRIMAL_INFEASIBLE, qp_lib.QPStatus.SOLVED, qp_lib.QPStatus.SOLVED], status


def test_centroidal_variants_need_their_rows(flat):
  m, mx, robot, q0, terms = flat
  Q, V = _states(m, q0, terms, 1, seed=5, speed=0.2)
  with pytest.raises(ValueError, match="centroidal_rows"):
    sim.run_trials(m, robot, Q, V, ctl.ANALYSIS_VARIANTS[-1], sim.Settings(max_time=0.01))


def _pushed(m, q0, terms, robot, n, seed, com_speed):
  """States near the keyframe whose CoM moves at ``com_speed`` horizontally, contact points at rest."""
  Q, _ = _states(m, q0, terms, n, seed=seed)
  T = terms(jnp.asarray(Q), jnp.zeros((n, m.nv)))
  rng = np.random.default_rng(seed)
  V = []
  for i in range(n):
    N = scipy.linalg.null_space(np.asarray(T.J[i]))
    a = rng.uniform(0, 2 * np.pi)
    want = com_speed * np.array([np.cos(a), np.sin(a), 0.0])
    V.append(N @ np.linalg.lstsq(np.asarray(T.M[i, :3]) @ N / robot.mass, want, rcond=None)[0])
  return Q, np.stack(V)


def test_straight_path_and_zero_angular_momentum_trials_keep_their_constraint(flat):
  m, mx, robot, q0, terms = flat
  Q, V = _pushed(m, q0, terms, robot, 3, seed=12, com_speed=0.4)
  s = sim.Settings(max_time=0.15, centroidal_rows=True)
  T = terms(jnp.asarray(Q), jnp.asarray(V))
  line = np.array(T.com_vel)
  line /= np.linalg.norm(line, axis=-1, keepdims=True)

  program = sim.make_program(m, robot, s._replace(chunk=10))  # one compilation for the three variants

  def run(variant):
    paths, trials = sim.com_paths(m, robot, Q, V, variant, s, every=10, program=program)
    assert paths.shape == (3, 16, 3) and np.all(trials.outcome != sim.Outcome.INFEASIBLE), trials
    np.testing.assert_allclose(paths[:, 0], np.asarray(T.com), atol=1e-12)
    off = paths - paths[:, :1]
    along = np.sum(off * line[:, None], -1)
    return along[:, -1], np.abs(off - along[..., None] * line[:, None]).max((1, 2))

  along, across = run(ctl.ANALYSIS_VARIANTS[-1])  # straight_path
  along_std, across_std = run(ctl.VARIANTS[0])
  along_L, _ = run(ctl.ANALYSIS_VARIANTS[-2])  # zero_angular_momentum
  # Measured over 0.3 s (the test runs 0.15 s): the straight-path CoM strayed
  # 0.06-0.26 mm off a 2-4 cm path, the standard one 3-8 mm.
  assert np.all(along > 0.01) and np.all(across < 0.02 * along), (along, across)
  assert np.all(across_std > 5 * across), (across_std, across)
  # Without angular momentum the CoM needs a longer way to stop (the predictor's
  # conservatism, Sec. V-E); measured over 0.3 s, 3.1-6.9 cm against 1.9-3.5 cm.
  assert np.all(along_L > along_std), (along_L, along_std)
