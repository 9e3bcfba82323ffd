"""Closed-form piece integration against the paper's formulas (via the oracle) and an ODE solver."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from capjax import integrate
from capjax.reference import integrate_lds


def _random_pieces(n, seed=0):
  rng = np.random.default_rng(seed)
  d0 = rng.uniform(0.05, 2.0, n)
  beta = rng.normal(0, 8, n)
  gamma = rng.choice([-1, 1], n) * 10 ** rng.uniform(-6, 1.5, n)
  gamma[: n // 10] = 0.0
  ab = rng.uniform(0.01, 1.0, n)
  return d0, beta, gamma, ab


def test_piece_matches_paper_formulas():
  d0, beta, gamma, ab = _random_pieces(2000)
  p = jax.vmap(integrate.piece)(jnp.asarray(d0), jnp.asarray(beta), jnp.asarray(gamma), jnp.asarray(ab))
  for i in range(len(d0)):
    a_end, da_end, dt, stopped = integrate_lds(0.0, d0[i], beta[i], gamma[i], ab[i])
    assert bool(p.stopped[i]) == bool(stopped), i
    np.testing.assert_allclose(float(p.du[i]), a_end, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(float(p.dalpha[i]), da_end, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(float(p.dt[i]), dt, rtol=1e-8, atol=1e-12)


def test_piece_matches_ode_solver():
  d0, beta, gamma, ab = _random_pieces(60, seed=1)
  for i in range(len(d0)):
    stop = lambda t, y: y[1]
    stop.terminal = True
    edge = lambda t, y: y[0] - ab[i]
    edge.terminal = True
    sol = solve_ivp(lambda t, y: [y[1], beta[i] + gamma[i] * y[0]], [0, 100], [0.0, d0[i]], events=[stop, edge],
                    rtol=1e-11, atol=1e-13, method="DOP853")
    p = integrate.piece(d0[i], beta[i], gamma[i], ab[i])
    np.testing.assert_allclose(float(p.du), sol.y[0, -1], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(float(p.dalpha), max(sol.y[1, -1], 0.0), rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(float(p.dt), sol.t[-1], rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("gamma", [0.0, 1e-12, -1e-12, 1e-5, -1e-5])
def test_derivatives_finite_across_gamma_zero(gamma):
  f = lambda d0, b, g, u: sum(integrate.piece(d0, b, g, u)[:3])
  for args in [(0.5, -2.0, gamma, 0.3), (0.5, -2.0, gamma, 10.0), (0.5, 2.0, gamma, 0.3)]:
    grads = jax.grad(f, argnums=(0, 1, 2, 3))(*map(jnp.asarray, args))
    assert all(np.isfinite(float(g)) for g in grads), (args, grads)


def test_tangent_stop_has_finite_derivatives():
  # disc = a0^2 - gamma d0^2 = 0: the stop is a double root.
  grads = jax.grad(lambda d0, a, g: integrate.piece(d0, a, g, 10.0).du, argnums=(0, 1, 2))(1.0, -2.0, 4.0)
  assert all(np.isfinite(float(g)) for g in grads)
