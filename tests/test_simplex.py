"""The dense simplex on its own, against SciPy's HiGHS on random LPs of the engine's form.

minimize sigma * t  s.t.  W lam + a t = b,  lam >= 0, t free, solved to the end with
the two-phase primal simplex, then moved along theta with dual pivots.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linprog

from capjax import simplex


def _solve(W, a, b0, b1, theta, sigma, tol=1e-9, iters=200):
  """Two-phase primal at theta = 0, then dual repair at theta. Returns (status, t*)."""
  lay = simplex.Layout(W.shape[1])
  lp = simplex.init(W, a, b0, b1, 0.0, sigma, tol)
  mode = 0
  for _ in range(iters):
    if mode < 2:
      c = simplex.primal_choice(lp, lay, mode == 0, 0.0, False, tol)
      if mode == 0 and (simplex.phase1_infeasibility(lp, lay, 0.0) <= 10 * tol or c.done or c.fail):
        if simplex.phase1_infeasibility(lp, lay, 0.0) > 10 * tol:
          return "infeasible", None
        mode = 1
        continue
      if mode == 1 and c.fail:
        return "unbounded", None
      if mode == 1 and c.done:
        mode = 2
        continue
    else:
      c = simplex.dual_choice(lp, lay, theta, False, tol)
      if c.fail:
        return "infeasible", None
      if c.done:
        beta, gamma = simplex.t_value(lp, lay)
        return "optimal", float(beta + gamma * theta)
    lp = simplex.apply(lp, c.r, c.j, True)
  return "iterations", None


def _random_lp(rng, n=16):
  W = rng.normal(size=(6, n))
  W[:3] = np.abs(W[:3]) * rng.choice([1, 1, -1], size=(3, n))
  a = rng.normal(size=6)
  lam = rng.exponential(size=n) * (rng.random(n) < 0.5)
  b0 = W @ lam + a * rng.normal()  # feasible at theta = 0 by construction
  b1 = rng.normal(size=6) * 0.3
  return W, a, b0, b1


@pytest.mark.parametrize("seed", range(200))
def test_matches_highs(seed):
  rng = np.random.default_rng(seed)
  W, a, b0, b1 = _random_lp(rng)
  theta = float(rng.uniform(0, 0.5))
  sigma = float(rng.choice([-1.0, 1.0]))
  status, value = _solve(*map(jnp.asarray, (W, a, b0, b1)), theta, sigma)
  n = W.shape[1]
  c = np.zeros(n + 1)
  c[-1] = sigma
  res = linprog(c, A_eq=np.hstack([W, a[:, None]]), b_eq=b0 + theta * b1,
                bounds=[(0, None)] * n + [(None, None)], method="highs")
  if status == "unbounded":
    # Unbounded is decided at theta = 0 and does not depend on theta.
    r0 = linprog(c, A_eq=np.hstack([W, a[:, None]]), b_eq=b0, bounds=[(0, None)] * n + [(None, None)],
                 method="highs")
    assert r0.status == 3
    return
  if status == "infeasible":
    assert res.status == 2, (res.status, res.message)
    return
  assert status == "optimal", status
  assert res.status == 0, res.message
  np.testing.assert_allclose(value, sigma * res.fun, rtol=1e-7, atol=1e-7)


def test_pivot_is_gauss_jordan():
  rng = np.random.default_rng(0)
  T = jnp.asarray(rng.normal(size=(8, 12)))
  out = np.asarray(simplex.pivot(T, 2, 5))
  np.testing.assert_allclose(out[:, 5], np.eye(8)[2], atol=1e-12)
  np.testing.assert_allclose(out[2], np.asarray(T[2]) / float(T[2, 5]), rtol=1e-12)
  np.testing.assert_array_equal(np.asarray(simplex.pivot(T, 2, 5, False)), np.asarray(T))


def test_pivot_row_scale_and_after_change_nothing_but_the_rows():
  # row_scale pivots the re-signed tableau in the same pass; after only orders the
  # pivot behind other reads of T, whatever their values (NaN, inf included).
  rng = np.random.default_rng(1)
  T = jnp.asarray(rng.normal(size=(8, 12)))
  s = jnp.asarray([1.0] * 7 + [-1.0])
  want = np.asarray(simplex.pivot(T * s[:, None], 3, 4))
  np.testing.assert_array_equal(np.asarray(simplex.pivot(T, 3, 4, True, s)), want)
  odd = (jnp.nan, jnp.inf, -jnp.inf, jnp.asarray([0.0, 1e308]), jnp.int32(-7))
  fn = jax.jit(lambda T, do: simplex.pivot(T, 3, 4, do, s, after=odd))
  np.testing.assert_array_equal(np.asarray(fn(T, True)), want)
  np.testing.assert_array_equal(np.asarray(fn(T, False)), np.asarray(T * s[:, None]))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_narrow_init_is_the_narrowed_full_init(dtype):
  # The loop kernels' LP, built without the full tableau, holds the full one's
  # lam columns (zero columns after them), basic values and basis, bitwise:
  # 300 random LPs in one jitted batch, a tenth of them without t (a = 0).
  rng = np.random.default_rng(7)
  n, B = 32, 300
  W, a, b0, b1 = (rng.normal(size=s).astype(dtype) for s in [(B, 6, n), (B, 6), (B, 6), (B, 6)])
  a[::10] = 0.0
  a[1::10, 2] = 40.0  # t's row by the largest |a| entry, not the first
  theta0, sigma = rng.normal(size=B).astype(dtype), np.where(np.arange(B) % 2, 1.0, -1.0).astype(dtype)
  lay = simplex.Layout(n)
  fn = jax.jit(jax.vmap(simplex.init, in_axes=(0, 0, 0, 0, 0, 0, None)))
  full = fn(W, a, b0, b1, theta0, sigma, 1e-9)
  assert full.T.shape == (B, 8, lay.n_cols) and full.rhs0 is None
  want = simplex.narrow(full, lay)
  assert want.T.shape == (B, 8, n) and want.basis.shape == (B, 6)
  for width in (32, 64):
    got = jax.jit(jax.vmap(functools.partial(simplex.init, width=width), in_axes=(0, 0, 0, 0, 0, 0, None)))(
        W, a, b0, b1, theta0, sigma, 1e-9)
    assert got.T.shape == (B, 8, width) and got.basis.shape == (B, 8)
    np.testing.assert_array_equal(np.asarray(got.T[..., :n]), np.asarray(want.T))
    assert not np.any(np.asarray(got.T[..., n:]))
    for name in ("rhs0", "rhs1", "t_row", "has_t"):
      np.testing.assert_array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)))
    np.testing.assert_array_equal(np.asarray(got.basis[:, :6]), np.asarray(want.basis))
    assert not np.any(np.asarray(got.basis[:, 6:]))
    # narrow's padded form is init's (the loop kernels start from it).
    padded = simplex.narrow(full, lay, width)
    jax.tree_util.tree_map(lambda x, y: np.testing.assert_array_equal(np.asarray(x), np.asarray(y)), padded, got)
  assert 0 < int(np.sum(np.asarray(full.has_t))) < B
  with pytest.raises(ValueError, match="narrower"):
    simplex.init(W[0], a[0], b0[0], b1[0], 0.0, 1.0, 1e-9, width=16)
  with pytest.raises(ValueError, match="narrower"):
    simplex.narrow(full, lay, 16)


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int32, np.bool_])
def test_argmin_argmax_pick_the_index_numpy_picks(dtype):
  # The engine's choices are two plain reductions instead of jnp.argmin's
  # (value, index) reduction; ties, infinities and NaN must pick as NumPy does.
  # 1,620 rows over 9 widths, 60 rows per jitted call, one compilation per width and function (one row at a
  # time, eagerly, each width compiled every op of both: 69 s of the suite in float64). Batches of 60 rows:
  # see the known defect below.
  rng = np.random.default_rng(1)
  pick_min, pick_max = jax.jit(jax.vmap(simplex.argmin)), jax.jit(jax.vmap(simplex.argmax))
  for n in (1, 2, 3, 5, 8, 13, 21, 34, 44):
    for _ in range(3):
      x = rng.integers(-3, 3, size=(60, n)).astype(dtype)
      if dtype in (np.float64, np.float32):
        x[rng.random(x.shape) < 0.1] = np.inf
        x[rng.random(x.shape) < 0.1] = -np.inf
        x[::3][rng.random((len(x[::3]), n)) < 0.05] = np.nan  # a third of the rows may hold NaN
      if dtype is not np.bool_:
        got = np.asarray(pick_min(jnp.asarray(x)))
        np.testing.assert_array_equal(got, np.argmin(x, axis=-1))
        assert got.dtype == np.int32
      got = np.asarray(pick_max(jnp.asarray(x)))
      np.testing.assert_array_equal(got, np.argmax(x, axis=-1))
      assert got.dtype == np.int32


@pytest.mark.xfail(strict=True, reason="known defect: XLA:CPU's min over the last axis of a (200, 21) float64 "
                   "array skips NaN (jax 0.10.2; 129 rows propagated it), so argmin's two reductions miss "
                   "NumPy's NaN pick; found 2026-12-22")
def test_argmin_picks_nan_in_a_batch_of_200_known_defect():
  rng = np.random.default_rng(1)
  x = rng.integers(-3, 3, size=(200, 21)).astype(np.float64)
  x[rng.random(x.shape) < 0.1] = -np.inf
  x[::3][rng.random((len(x[::3]), 21)) < 0.05] = np.nan
  assert np.isnan(x).any(-1).sum() > 10
  np.testing.assert_array_equal(np.asarray(jax.jit(jax.vmap(simplex.argmin))(jnp.asarray(x))), np.argmin(x, -1))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_one_reduction_picks_as_either_rule_did(dtype):
  # _pick replaces "Dantzig's index, Bland's index, select one": the same index
  # under both rules, on ties, with no candidate and with zero magnitudes (-0.0).
  # Vmapped over 75 cases per width: one compilation per width and rule.
  rng = np.random.default_rng(2)
  for n in (1, 6, 41, 44):
    cand = rng.random((75, n)) < 0.5
    cand[::10] = False
    magnitude = rng.integers(0, 3, size=(75, n)).astype(dtype)  # many ties, zeros among them
    order = np.stack([rng.permutation(100)[:n] for _ in range(75)]).astype(np.int32)
    for bland in (False, True):
      want = (np.argmin(np.where(cand, order, np.iinfo(np.int32).max), axis=-1) if bland
              else np.argmax(np.where(cand, magnitude, -1.0), axis=-1))
      got = jax.vmap(simplex._pick, (0, 0, 0, None))(jnp.asarray(cand), -jnp.asarray(magnitude),
                                                    jnp.asarray(order), jnp.asarray(bland))
      np.testing.assert_array_equal(np.asarray(got), want, err_msg=f"n={n}, bland={bland}")
      assert got.dtype == jnp.int32
