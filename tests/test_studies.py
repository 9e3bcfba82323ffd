"""The gradient-based studies (capjax.studies): max push, worst push, contact placement.

Small on purpose (200 states, the whole file about a minute on two cores): the large runs are scripts/study_*.py. Batch shapes are reused
so that each compiled program serves several checks.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import Status, studies
from capjax.studies import PushStatus

TESTDATA = Path(__file__).resolve().parent / "data" / "capturability_cases.npz"

N = 200  # states of the max-push checks; also the batch of every dense sampling below
TOL = 1e-6
BAD = 3  # the first rows carry bad input: a NaN CoM, a zero direction, an infinite one

# One compiled search (under the caller's jit) serves every max-push call here.
_max_push = jax.jit(lambda state, d: studies.max_push(state, d, tol=TOL))


def _states():
  """200 two-contact states (100 coplanar, 100 not): the outside test data, else random ones."""
  if TESTDATA.exists():
    data = np.load(TESTDATA)
    cat = lambda k: np.concatenate([data["s2_" + k], data["s2c_" + k]])
    contacts = capjax.make_contacts(cat("points"), cat("normals"), cat("mu")[:, None])
    return capjax.CentroidalState(com=jnp.asarray(cat("com")), com_vel=jnp.asarray(cat("com_vel")),
                                  mass=jnp.asarray(cat("mass")), contacts=contacts)
  return capjax.scenarios.random_multi_contact(jax.random.PRNGKey(11), N, 2)


@pytest.fixture(scope="module")
def pushes():
  """The states and random unit directions, searched by Newton (under jit) and by bisection."""
  state = _states()
  d = jax.random.normal(jax.random.PRNGKey(12), (N, 3))
  d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
  d = d.at[1].set(0.0).at[2, 0].set(jnp.inf)
  state = capjax.CentroidalState(com=state.com.at[0, 0].set(jnp.nan), com_vel=state.com_vel, mass=state.mass,
                                 contacts=state.contacts)
  return state, d, _max_push(state, d), studies.bisection(state, d, tol=TOL)


def _one(state, i, n=N):
  """State ``i`` repeated ``n`` times (the batch shape of the compiled search)."""
  return jax.tree_util.tree_map(lambda x: jnp.repeat(x[i:i + 1], n, axis=0), state)


def test_bad_input_is_a_status_not_a_nan(pushes):
  _, _, newton, bis = pushes
  for r in (newton, bis):
    for x in jax.tree_util.tree_leaves(r):
      assert np.all(np.isfinite(np.asarray(x, float)))
    assert int(r.status[0]) == PushStatus.NOT_CAPTURABLE  # NaN CoM: INVALID_INPUT, not capturable
    assert int(r.status[1]) == PushStatus.INVALID_DIRECTION and int(r.status[2]) == PushStatus.INVALID_DIRECTION
    assert np.all(np.asarray(r.s)[:BAD] == 0)


def test_max_push_brackets_a_label_change(pushes):
  state, d, newton, _ = pushes
  status = np.asarray(newton.status)[BAD:]
  conv = status == PushStatus.CONVERGED
  assert conv.sum() >= 30  # the sample has enough capturable states to mean something
  assert set(np.unique(status)) <= {PushStatus.CONVERGED, PushStatus.NOT_CAPTURABLE, PushStatus.AT_CAP}
  # The labels, straight from the engine (one batch): at rest, at lo, at lo + 2 tol.
  s = np.asarray(newton.s)
  d = jnp.where(jnp.isfinite(d), d, 0.0)
  v = jnp.concatenate([state.com_vel, state.com_vel + s[:, None] * d, state.com_vel + (s + 2 * TOL)[:, None] * d])
  three = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, x, x]), state)
  lab = np.asarray(capjax.capturability(three.com, v, three.contacts).capturable)
  rest, at, past = lab[BAD:N], lab[N + BAD:2 * N], lab[2 * N + BAD:]
  # Not capturable at rest: answer 0 after one evaluation.
  np.testing.assert_array_equal(status == PushStatus.NOT_CAPTURABLE, ~rest)
  assert np.all(s[BAD:][~rest] == 0) and np.all(np.asarray(newton.n_evals)[BAD:][~rest] == 1)
  assert np.all(np.asarray(newton.hi - newton.lo)[BAD:][conv] <= TOL)
  # Crossings between statuses with exact derivatives are clean; C3.3 swings can
  # flip the label at the 1e-6 scale (and with the batch's rounding), so those
  # need only agree mostly.
  lo_st, hi_st = np.asarray(newton.status_lo)[BAD:], np.asarray(newton.status_hi)[BAD:]
  clean = conv & (lo_st == Status.C3_1) & np.isin(hi_st, [Status.C1, Status.C2])
  assert clean.sum() >= 20
  assert np.all(at[clean]) and not np.any(past[clean])
  assert np.mean(at[conv] & ~past[conv]) >= 0.95


def test_max_push_agrees_with_bisection_with_fewer_evaluations(pushes):
  _, _, newton, bis = pushes
  np.testing.assert_array_equal(newton.status, bis.status)
  conv = np.asarray(newton.converged)
  assert not conv[:BAD].any()
  gap = np.abs(np.asarray(newton.s - bis.s))[conv]
  # Same bracket, same label change (several changes inside one bracket may differ).
  assert np.mean(gap <= TOL) >= 0.97
  clean = conv & (np.asarray(newton.status_lo) == Status.C3_1) & (np.asarray(newton.status_hi) == Status.C1)
  assert np.all(np.abs(np.asarray(newton.s - bis.s))[clean] <= TOL)
  e_n, e_b = np.asarray(newton.n_evals)[conv], np.asarray(bis.n_evals)[conv]
  assert e_n.mean() < 0.6 * e_b.mean(), (e_n.mean(), e_b.mean())
  assert np.asarray(newton.n_newton)[conv].mean() >= 1
  assert np.all(np.asarray(bis.n_newton) == 0)


def test_worst_push_against_sampled_directions(pushes):
  state, _, newton, _ = pushes
  idx = np.nonzero(np.asarray(newton.converged))[0][:3]
  sub = jax.tree_util.tree_map(lambda x: x[idx], state)
  w = studies.worst_push(sub, n_starts=6, n_steps=20, tol=TOL)
  assert w.s.shape == (3,) and w.path.shape == (20, 3, 6, 3) and w.history.shape == (20, 3)
  assert np.all(np.asarray(w.converged))
  assert np.all(np.asarray(w.n_grad) > 0) and np.all(np.asarray(w.n_evals) > 6 * 20)
  assert np.all(np.diff(np.asarray(w.history), axis=0) <= 0)  # best so far
  np.testing.assert_allclose(np.linalg.norm(np.asarray(w.direction), axis=-1), 1.0, rtol=1e-12)
  for j, i in enumerate(idx):
    # 599 lattice directions and worst_push's own, in three batches of N.
    dirs = jnp.concatenate([studies.fibonacci_sphere(3 * N - 1), w.direction[j][None]])
    one = _one(state, i)
    res = [_max_push(one, dirs[k * N:(k + 1) * N]) for k in range(3)]
    s_all = np.concatenate([np.where(np.asarray(r.converged), np.asarray(r.s), np.inf) for r in res])
    s_dense = s_all[:-1]
    # A coarse set (every 8th of the lattice, 75 directions): the optimizer beats it.
    assert w.s[j] <= s_dense[::8].min() + 1e-3
    # The dense minimum bounds it from below, up to the sampling's resolution.
    assert w.s[j] >= s_dense.min() - 0.02
    # And its answer is a real max-push distance along its direction.
    assert abs(s_all[-1] - float(w.s[j])) <= 1e-5


def test_optimize_contact_improves_and_matches_grid():
  problem = studies.hand_on_wall(jax.random.PRNGKey(3), n_pushes=16)
  res = studies.optimize_contact(problem, n_steps=30, learning_rate=0.1)
  grid = studies.grid_search_contact(problem, n=7)
  assert float(res.value) > float(res.value0) + 1.0
  assert float(res.capturable) >= float(res.capturable0)
  lo, hi = np.asarray(problem.lower), np.asarray(problem.upper)
  assert np.all(np.asarray(res.history_p) >= lo - 1e-12) and np.all(np.asarray(res.history_p) <= hi + 1e-12)
  # The grid (spacing (hi - lo) / 6) finds the same place, and no better value.
  spacing = (hi - lo) / 6
  assert np.all(np.abs(np.asarray(res.p - grid.p)) <= spacing), (res.p, grid.p)
  assert float(res.value) >= float(grid.value) - 1e-2
  assert int(grid.n_evals) == 49 * 16 and int(res.n_evals) == 31 * 16
  for x in jax.tree_util.tree_leaves((res, grid)):
    assert np.all(np.isfinite(np.asarray(x, float)))
