"""The fixed-cap ADMM QP solver against Clarabel (float64 interior point) on random instances."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from capjax.balance.qp import QPSettings, QPStatus, qp_cost, solve_qp, solve_qp_batch
from capjax.reference.qp import reference_qp

pytest.importorskip("clarabel")

solve_batch = jax.jit(jax.vmap(lambda P, q, A, l, u: solve_qp(P, q, A, l, u)))


def _random_qp(rng, n, meq, mineq, rank=None):
  F = rng.normal(size=(n, rank or n // 2))
  P = F @ F.T + 1e-3 * np.eye(n)
  q = rng.normal(size=n)
  A = rng.normal(size=(meq + mineq, n)) * rng.uniform(0.1, 10.0, (meq + mineq, 1))  # rows of mixed scale
  b = A @ rng.normal(size=n)
  lo = b[meq:] - rng.uniform(0.0, 1.0, mineq)
  hi = b[meq:] + rng.uniform(0.0, 1.0, mineq)
  return P, q, A, np.concatenate([b[:meq], lo]), np.concatenate([b[:meq], hi])


def _violation(A, l, u, x, eps=QPSettings().eps_abs):
  """Bound violation over the solver's own tolerance, ``eps_abs + eps_rel * max|Ax|`` (OSQP's test)."""
  Ax = A @ x
  return np.max(np.maximum(np.maximum(Ax - u, l - Ax), 0.0)) / (eps + eps * np.abs(Ax).max())


def test_random_feasible_qps_match_clarabel():
  rng = np.random.default_rng(0)
  probs = [_random_qp(rng, 50, 15, 50) for _ in range(200)]
  sol = solve_batch(*[jnp.asarray(np.stack(p)) for p in zip(*probs)])
  status = np.asarray(sol.status)
  assert np.all(status == QPStatus.SOLVED), np.bincount(status)
  for i, (P, q, A, l, u) in enumerate(probs):
    ref = reference_qp(P, q, A, l, u)
    assert ref.status == "solved"
    x = np.asarray(sol.x[i])
    cost = 0.5 * x @ P @ x + q @ x
    assert abs(cost - ref.cost) <= 1e-4 * (1.0 + abs(ref.cost)), (i, cost, ref.cost)
    assert _violation(A, l, u, x) <= 1.0, i


def test_infeasible_qps_are_reported():
  rng = np.random.default_rng(1)
  probs = []
  for _ in range(40):
    P, q, A, l, u = _random_qp(rng, 30, 5, 30)
    # A copy of the last inequality row whose interval lies beyond the original's.
    gap = rng.uniform(0.01, 1.0)
    probs.append((P, q, np.vstack([A, A[-1:]]), np.append(l, u[-1] + gap), np.append(u, u[-1] + gap + 1.0)))
  sol = solve_batch(*[jnp.asarray(np.stack(p)) for p in zip(*probs)])
  for i, p in enumerate(probs):
    assert reference_qp(*p).status == "infeasible"
  np.testing.assert_array_equal(np.asarray(sol.status), QPStatus.PRIMAL_INFEASIBLE)


def test_warm_start_converges_faster_and_to_the_same_point():
  rng = np.random.default_rng(2)
  P, q, A, l, u = map(jnp.asarray, _random_qp(rng, 40, 10, 40))
  cold = solve_qp(P, q, A, l, u)
  warm = solve_qp(P, q + 1e-3, A, l, u, init=cold)
  again = solve_qp(P, q + 1e-3, A, l, u)
  assert int(warm.status) == int(again.status) == QPStatus.SOLVED
  assert int(warm.iterations) < int(again.iterations)
  np.testing.assert_allclose(float(qp_cost(P, q + 1e-3, warm.x)), float(qp_cost(P, q + 1e-3, again.x)), rtol=1e-4)


def test_iteration_cap_is_a_status_not_an_error():
  rng = np.random.default_rng(3)
  P, q, A, l, u = map(jnp.asarray, _random_qp(rng, 40, 10, 40))
  s = solve_qp(P, q, A, l, u, settings=QPSettings(max_steps=25))
  assert int(s.status) == QPStatus.MAX_STEPS and int(s.iterations) == 25
  assert np.all(np.isfinite(np.asarray(s.x)))


def test_batch_solve_gathers_hard_lanes_and_matches_the_plain_solve():
  # Mixed difficulty: a well-scaled half and a badly scaled half (rows of mixed scale
  # need hundreds of iterations); a capacity of 10% forces several rounds.
  rng = np.random.default_rng(4)
  probs = [_random_qp(rng, 30, 8, 30) for _ in range(40)]
  args = [jnp.asarray(np.stack(p)) for p in zip(*probs)]
  s = QPSettings(max_steps=1000)
  plain = jax.jit(jax.vmap(lambda P, q, A, l, u: solve_qp(P, q, A, l, u, settings=s)))(*args)
  batch = jax.jit(lambda *a: solve_qp_batch(*a, settings=s, stages=((25, 1.0), (975, 0.1))))(*args)
  its = np.asarray(plain.iterations)
  assert np.sum(its > 25) > 4, its  # more hard lanes than one round's 4 slots
  np.testing.assert_array_equal(np.asarray(batch.status), np.asarray(plain.status))
  assert np.all(np.asarray(batch.status) == QPStatus.SOLVED)
  for i, (P, q, A, l, u) in enumerate(probs):
    ref = reference_qp(P, q, A, l, u)
    x = np.asarray(batch.x[i])
    assert abs(qp_cost(P, q, x) - ref.cost) <= 1e-4 * (1.0 + abs(ref.cost)), i
    assert _violation(A, l, u, x) <= 1.0, i
  # inactive lanes take only the first stage
  idle = solve_qp_batch(*args, settings=s, stages=((25, 1.0), (975, 0.1)), active=jnp.zeros(40, bool))
  hard = its > 25
  assert np.all(np.asarray(idle.status)[hard] == QPStatus.MAX_STEPS)
  assert np.all(np.asarray(idle.iterations)[hard] == 25)


def test_a_control_loops_plan_matches_the_plain_warm_started_solve():
  # The controller's plan, (0, 1) then (500, 0.25): the warm start polished on
  # every lane, the active-set updates and ADMM only on the lanes that need them
  # (gathered). Each lane must get what one warm-started solve_qp gives it.
  rng = np.random.default_rng(6)
  probs = [_random_qp(rng, 30, 8, 30) for _ in range(40)]
  P, q, A, l, u = [jnp.asarray(np.stack(p)) for p in zip(*probs)]
  s = QPSettings(max_steps=500, polish_updates=2)
  warm = jax.vmap(lambda *a: solve_qp(*a, settings=s))(P, q, A, l, u)
  # Nearby problems: small steps keep the active set, large ones change it.
  q2 = q + jnp.asarray(rng.normal(size=q.shape) * np.repeat([1e-4, 3e-2, 0.3, 3.0], 10)[:, None])
  plain = jax.jit(jax.vmap(lambda P, q, A, l, u, w: solve_qp(P, q, A, l, u, settings=s, init=w)))(P, q2, A, l, u, warm)
  batch = jax.jit(lambda *a: solve_qp_batch(*a, settings=s, init=warm, stages=((0, 1.0), (500, 0.25))))(
      P, q2, A, l, u)
  its, pol = np.asarray(plain.iterations), np.asarray(plain.polished)
  # every path taken: polished at once, after the updates, after ADMM; and more
  # lanes for the updates than the 10 slots of one round
  alone = np.asarray(jax.vmap(lambda P, q, A, l, u, w: solve_qp(P, q, A, l, u, init=w, settings=s._replace(
      max_steps=0, polish_updates=0)))(P, q2, A, l, u, warm).polished)
  by_updates = pol & (its == 0) & ~alone
  assert np.sum(alone) > 0 and np.sum(by_updates) > 0 and np.sum(its > 0) >= 5, (alone, pol, its)
  assert np.sum(~alone) > 10, alone
  np.testing.assert_array_equal(np.asarray(batch.status), np.asarray(plain.status))
  np.testing.assert_array_equal(np.asarray(batch.polished), pol)
  np.testing.assert_array_equal(np.asarray(batch.iterations), its)
  np.testing.assert_allclose(np.asarray(batch.x), np.asarray(plain.x), rtol=1e-7, atol=1e-9)


def test_warm_start_from_the_solution_polishes_without_iterating():
  rng = np.random.default_rng(5)
  P, q, A, l, u = map(jnp.asarray, _random_qp(rng, 40, 10, 40))
  cold = solve_qp(P, q, A, l, u)
  assert bool(cold.polished)
  again = solve_qp(P, q, A, l, u, init=cold)
  assert int(again.status) == QPStatus.SOLVED and bool(again.polished) and int(again.iterations) == 0
  np.testing.assert_allclose(np.asarray(again.x), np.asarray(cold.x), rtol=1e-8, atol=1e-8)


def test_a_bound_with_a_tiny_multiplier_joins_the_polish_by_its_position():
  # x0 = 1 is held by a multiplier of 2e8 (a heavy cost pulls it to 2); x1 >= 0 is active with a multiplier
  # of 2e-3, below the polish's relative threshold (1e-7 of the largest). Guessing from the multipliers alone
  # drops the bound and the polish fails (the controller's QPs do this mid-run); with polish_bound_tol the
  # row at its bound joins the guess, the polish succeeds and gives the exact optimum (1, 0).
  P = jnp.diag(jnp.array([2e8, 2e-3]))
  q = jnp.array([-4e8, 2e-3])
  A = jnp.eye(2)
  l, u = jnp.array([1.0, 0.0]), jnp.array([1.0, 10.0])
  s = QPSettings(eps_abs=1e-3, eps_rel=1e-3)
  plain = solve_qp(P, q, A, l, u, settings=s)
  assert int(plain.status) == QPStatus.SOLVED and not bool(plain.polished)
  sol = solve_qp(P, q, A, l, u, settings=s._replace(polish_bound_tol=1e-3))
  assert int(sol.status) == QPStatus.SOLVED and bool(sol.polished)
  np.testing.assert_allclose(np.asarray(sol.x), [1.0, 0.0], atol=1e-12)
  assert float(sol.y[1]) == pytest.approx(-2e-3, rel=1e-6)  # an active lower bound: a negative multiplier
  assert int(sol.iterations) < int(plain.iterations)
