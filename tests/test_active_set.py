"""The active-set QP solve (DAQP through a host callback) against Clarabel (float64 interior point)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from capjax.balance import active_set
from capjax.balance.qp import QPStatus
from capjax.reference.qp import reference_qp

pytest.importorskip("clarabel")
pytest.importorskip("daqp")

N, MEQ, MGEN = 40, 10, 30  # unknowns, equality rows, two-sided general rows; every unknown also has a bound row
LAYOUT = active_set.BoundLayout(rows=np.arange(MEQ + MGEN, MEQ + MGEN + N), cols=np.arange(N))
_solve = jax.jit(lambda P, q, A, l, u, init: active_set.solve_batch(P, q, A, l, u, init=init, bounds=LAYOUT))
_cold = jax.jit(lambda P, q, A, l, u: active_set.solve_batch(P, q, A, l, u, bounds=LAYOUT))


def _random_qp(rng, infeasible=False):
  """A QP shaped like the controller's: equalities, two-sided rows, bounds on every unknown, rows of mixed
  scale and a cost with one nearly free block (the controller's base has a 2e-8 weight)."""
  F = rng.normal(size=(N, N // 2))
  P = F @ F.T + 1e-3 * np.eye(N)
  P[:6, :] *= 1e-8
  P[:, :6] *= 1e-8
  P[:6, :6] += 2e-8 * np.eye(6)
  q = rng.normal(size=N) * 10.0
  x0 = rng.uniform(-0.5, 0.5, N)
  G = rng.normal(size=(MEQ + MGEN, N)) * rng.uniform(0.1, 100.0, (MEQ + MGEN, 1))
  b = G @ x0
  lo = np.concatenate([b[:MEQ], b[MEQ:] - rng.uniform(0.0, 1.0, MGEN)])
  hi = np.concatenate([b[:MEQ], b[MEQ:] + rng.uniform(0.0, 1.0, MGEN)])
  scale = rng.uniform(0.5, 5.0, N)  # a bound row reads scale_j x_j
  A = np.vstack([G, np.diag(scale)])
  l = np.concatenate([lo, -scale])
  u = np.concatenate([hi, scale])
  if infeasible:  # a general row's interval moved past what the bounds allow
    k = MEQ + rng.integers(MGEN)
    reach = np.abs(G[k]).sum()
    l[k], u[k] = reach + 1.0, reach + 2.0
  return P, q, A, l, u


def _batch(probs):
  return [jnp.asarray(np.stack(p)) for p in zip(*probs)]


def _violation(A, l, u, x):
  Ax = A @ x
  return np.max(np.maximum(np.maximum(Ax - u, l - Ax), 0.0)) / (1.0 + np.abs(Ax).max())


@pytest.fixture(scope="module")
def feasible():
  rng = np.random.default_rng(0)
  probs = [_random_qp(rng) for _ in range(300)]
  return probs, _cold(*_batch(probs))


def test_random_qps_match_clarabel(feasible):
  probs, sol = feasible
  status = np.asarray(sol.status)
  assert np.all(status == QPStatus.SOLVED), np.bincount(status)
  for i, (P, q, A, l, u) in enumerate(probs):
    ref = reference_qp(P, q, A, l, u)
    assert ref.status == "solved", i
    x = np.asarray(sol.x[i])
    cost = 0.5 * x @ P @ x + q @ x
    assert abs(cost - ref.cost) <= 1e-6 * (1.0 + abs(ref.cost)), (i, cost, ref.cost)
    assert _violation(A, l, u, x) <= 1e-6, i
    # the multipliers are the QP's: stationarity holds in the problem's units
    y = np.asarray(sol.y[i])
    assert np.abs(P @ x + q + A.T @ y).max() <= 1e-6 * (1.0 + np.abs(q).max() + np.abs(A.T @ y).max()), i


def test_infeasible_qps_are_reported():
  rng = np.random.default_rng(1)
  probs = [_random_qp(rng, infeasible=True) for _ in range(40)]
  for p in probs:
    assert reference_qp(*p).status == "infeasible"
  sol = _cold(*_batch(probs))
  np.testing.assert_array_equal(np.asarray(sol.status), QPStatus.PRIMAL_INFEASIBLE)


def test_a_warm_start_from_the_solution_ends_at_once_on_the_same_cost(feasible):
  probs, sol = feasible
  warm = _solve(*_batch(probs), sol)
  assert np.all(np.asarray(warm.status) == QPStatus.SOLVED)
  assert np.mean(np.asarray(warm.iterations)) < 0.25 * np.mean(np.asarray(sol.iterations))
  for i, (P, q, *_rest) in enumerate(probs[:50]):
    c = lambda x: 0.5 * x @ P @ x + q @ x
    a, b = np.asarray(sol.x[i]), np.asarray(warm.x[i])
    assert abs(c(a) - c(b)) <= 1e-9 * (1.0 + abs(c(a))), i


def test_inactive_and_non_finite_lanes_are_left_alone(feasible):
  probs, sol = feasible
  P, q, A, l, u = _batch(probs[:8])
  init = jax.tree_util.tree_map(lambda a: a[:8], sol)
  q = q.at[3].set(jnp.nan)
  active = jnp.ones(8, bool).at[5].set(False)
  out = jax.jit(lambda *a: active_set.solve_batch(*a[:5], init=a[5], active=a[6], bounds=LAYOUT))(
      P, q, A, l, u, init, active)
  status = np.asarray(out.status)
  assert status[3] == QPStatus.MAX_STEPS  # a status, never a NaN
  assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree_util.tree_leaves(out))
  for a, b in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(init)):
    np.testing.assert_array_equal(np.asarray(a)[5], np.asarray(b)[5])  # inactive: init unchanged
  assert np.all(status[[0, 1, 2, 4, 6, 7]] == QPStatus.SOLVED)


def test_float32_problems_solve_to_float32_results(feasible):
  probs, sol = feasible
  batch = [x.astype(jnp.float32) for x in _batch(probs[:16])]
  out = _cold(*batch)
  assert out.x.dtype == jnp.float32 and out.y.dtype == jnp.float32
  assert np.all(np.asarray(out.status) == QPStatus.SOLVED)
  np.testing.assert_allclose(np.asarray(out.x), np.asarray(sol.x[:16]), rtol=1e-3, atol=1e-3)


def test_the_layout_must_name_each_row_and_column_once():
  with pytest.raises(ValueError, match="once"):
    P, q, A, l, u = _random_qp(np.random.default_rng(2))
    active_set.solve_batch(*[x[None] for x in (P, q, A, l, u)],
                           bounds=active_set.BoundLayout(rows=np.array([40, 41]), cols=np.array([0, 0])))
