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


def test_piece_from_rest_matches_ode_solver():
  # The C3.3 restarts start at rest: a0 > 0 against gamma < 0 swings out and
  # stops at u = 2 a0 / -gamma after pi / sqrt(-gamma), a0 < 0 stops at once,
  # gamma >= 0 with a0 > 0 never stops.
  rng = np.random.default_rng(2)
  n = 80
  a0 = rng.uniform(-3, 3, n)
  gamma = rng.choice([-1, 1], n) * 10 ** rng.uniform(-3, 1.5, n)
  ab = rng.uniform(0.01, 2.0, n)
  for i in range(n):
    p = integrate.piece(0.0, a0[i], gamma[i], ab[i])
    if a0[i] < 0:
      assert bool(p.stopped) and float(p.du) == 0.0 and float(p.dt) == 0.0
      continue
    stop = lambda t, y: y[1]
    stop.terminal, stop.direction = True, -1
    edge = lambda t, y: y[0] - ab[i]
    edge.terminal = True
    sol = solve_ivp(lambda t, y: [y[1], a0[i] + gamma[i] * y[0]], [0, 100], [0.0, 0.0], events=[stop, edge],
                    rtol=1e-11, atol=1e-13, method="DOP853")
    assert bool(p.stopped) == (sol.t_events[0].size > 0), i
    np.testing.assert_allclose(float(p.du), sol.y[0, -1], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(float(p.dalpha), max(sol.y[1, -1], 0.0), rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(float(p.dt), sol.t[-1], rtol=1e-7, atol=1e-9)
    if p.stopped:
      np.testing.assert_allclose(float(p.dt), np.pi / np.sqrt(-gamma[i]), rtol=1e-9)


def test_derivatives_finite_from_rest():
  f = lambda d0, b, g, u: sum(integrate.piece(d0, b, g, u)[:3])
  for args in [(0.0, 2.0, -4.0, 10.0), (0.0, 2.0, -4.0, 0.3), (0.0, -2.0, -4.0, 1.0), (0.0, 0.0, -4.0, 1.0),
               (0.0, 2.0, 4.0, 1.0), (0.0, 2.0, 0.0, 1.0)]:
    grads = jax.grad(f, argnums=(0, 1, 2, 3))(*map(jnp.asarray, args))
    assert all(np.isfinite(float(g)) for g in grads), (args, grads)
