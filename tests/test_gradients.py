"""Derivatives of the margin, final_com and stop_time against central finite differences.

One random direction per state in com, com_vel, the contact points and the
mass at once: the forward-mode derivative along it must match the central
difference, and reverse mode must agree with forward mode. States whose
discrete path changes within the difference step (a breakpoint or case
boundary) are recognized by their status and by one-sided differences that
disagree, and are only checked for finiteness.

Normals and mu are checked for finiteness only: with rectangular contacts
(four corners with parallel cones) the LP optimum is often degenerate, and the
margin then has a kink along most directions in the normals (the one-sided
derivatives differ), so no derivative can match both sides; see README,
"Differentiability".
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import Status, scenarios

from conftest import SETTINGS

N_STATES = 500
EXACT = (Status.C1, Status.C2, Status.C3_1, Status.UNBOUNDED_DECELERATION, Status.ZERO_VELOCITY,
         Status.NO_STATIC_REGION, Status.C3_2_2, Status.C3_3)


def _inputs(state):
  c = state.contacts
  return dict(com=state.com, com_vel=state.com_vel, points=c.points, normals=c.normals, mu=c.mu, mass=state.mass)


def _fn(mask):
  def f(x):
    r = capjax.capturability(x["com"], x["com_vel"], capjax.Contacts(x["points"], x["normals"], x["mu"], mask),
                             x["mass"])
    return dict(margin=r.margin, final_com=r.final_com, stop_time=r.stop_time), r
  return f


SMOOTH_INPUTS = ("com", "com_vel", "points", "mass")


def _direction(x, key, inputs=SMOOTH_INPUTS):
  keys = jax.random.split(key, len(x))
  scale = dict(com=0.05, com_vel=0.2, points=0.02, normals=0.2, mu=0.05, mass=5.0)
  return {k: (scale[k] if k in inputs else 0.0) * jax.random.normal(kk, v.shape, v.dtype)
          for (k, v), kk in zip(sorted(x.items()), keys)}


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_directional_derivatives_match_central_differences(setting):
  k, coplanar = SETTINGS[setting]
  state = scenarios.random_multi_contact(jax.random.PRNGKey(7), N_STATES, k, coplanar=coplanar)
  x = _inputs(state)
  f = _fn(state.contacts.mask)
  d = _direction(x, jax.random.PRNGKey(8))
  res0 = f(x)[1]
  out0, tan = jax.jvp(lambda x: f(x)[0], (x,), (d,))
  h = 1e-6
  shift = lambda s: jax.tree_util.tree_map(lambda a, b: a + s * b, x, d)
  (op, rp), (om, rm) = f(shift(h)), f(shift(-h))
  same = lambda a, b: np.asarray(a) == np.asarray(b)
  path = same(rp.status, res0.status) & same(rm.status, res0.status)
  status = np.asarray(res0.status)
  exact = np.isin(status, EXACT)
  worst, kept = 0.0, path & exact
  for name in ("margin", "final_com", "stop_time"):
    t = np.asarray(tan[name]).reshape(N_STATES, -1)
    assert np.all(np.isfinite(t)), name
    c = (np.asarray(op[name]) - np.asarray(om[name])).reshape(N_STATES, -1) / (2 * h)
    fwd = (np.asarray(op[name]) - np.asarray(out0[name])).reshape(N_STATES, -1) / h
    bwd = (np.asarray(out0[name]) - np.asarray(om[name])).reshape(N_STATES, -1) / h
    # One-sided differences that disagree: a kink within the step.
    smooth = np.all(np.abs(fwd - bwd) <= 1e-4 * (1 + np.abs(c)), axis=1)
    kept = kept & smooth
  assert kept.mean() > 0.9, (kept.mean(), np.bincount(status[~kept]))
  for name in ("margin", "final_com", "stop_time"):
    t = np.asarray(tan[name]).reshape(N_STATES, -1)[kept]
    c = ((np.asarray(op[name]) - np.asarray(om[name])).reshape(N_STATES, -1) / (2 * h))[kept]
    err = np.abs(t - c) / np.maximum(1.0, np.abs(c))
    worst = max(worst, float(err.max()))
    assert err.max() <= 1e-5, (name, float(err.max()), np.flatnonzero(kept)[np.argmax(err.max(1))])
  # Reverse mode agrees with forward mode: <grad of w . margin, d> = w . jvp.
  w = jax.random.normal(jax.random.PRNGKey(9), (N_STATES,))
  g = jax.grad(lambda x: jnp.sum(w * f(x)[0]["margin"]))(x)
  lhs = sum(float(jnp.sum(g[key] * d[key])) for key in x)
  rhs = float(jnp.sum(w * tan["margin"]))
  assert abs(lhs - rhs) <= 1e-8 * (1 + abs(rhs)), (lhs, rhs)
  # Normals and mu: finite (see the module docstring).
  dn = _direction(x, jax.random.PRNGKey(10), inputs=("normals", "mu"))
  _, tan_n = jax.jvp(lambda x: f(x)[0], (x,), (dn,))
  g = jax.grad(lambda x: jnp.sum(w * f(x)[0]["margin"]))(x)
  for leaf in jax.tree_util.tree_leaves((tan_n, g)):
    assert np.all(np.isfinite(np.asarray(leaf)))


def test_derivatives_stay_finite_at_breakpoints_and_case_boundaries():
  """Zero velocity, speeds at the zero-velocity threshold, a CoM on the static boundary, a push at the label boundary."""
  eye = jnp.eye(3)
  feet = capjax.concat_contacts(capjax.rectangle_contacts(jnp.array([0.0, 0.1, 0.0]), eye),
                                capjax.rectangle_contacts(jnp.array([0.0, -0.1, 0.0]), eye))
  com = jnp.array([0.0, 0.0, 0.9])
  vels = [jnp.zeros(3), jnp.array([1e-9, 0.0, 0.0]), jnp.array([1e-12, 1e-12, 0.0]), jnp.array([0.0, 0.0, -0.5]),
          jnp.array([0.0, 0.0, 0.5])]
  # Bisect the push along x to the label boundary (within 1e-12 m/s).
  lo, hi = 0.0, 5.0
  for _ in range(45):
    mid = 0.5 * (lo + hi)
    ok = bool(capjax.capturability(com, jnp.array([mid, 0.0, 0.0]), feet).capturable)
    lo, hi = (mid, hi) if ok else (lo, mid)
  vels += [jnp.array([lo, 0.0, 0.0]), jnp.array([hi, 0.0, 0.0])]
  # CoM exactly over the edge of the support (x = 0.1) and just beyond.
  coms = [com, jnp.array([0.1, 0.0, 0.9]), jnp.array([0.1 + 1e-12, 0.0, 0.9])]
  for c in coms:
    for v in vels:
      def f(c, v, p, n, mu):
        r = capjax.capturability(c, v, capjax.Contacts(p, n, mu, feet.mask))
        return r.margin + r.stop_time + jnp.sum(r.final_com)
      grads = jax.grad(f, argnums=(0, 1, 2, 3, 4))(c, v, feet.points, feet.normals, feet.mu)
      for g in grads:
        assert np.all(np.isfinite(np.asarray(g))), (c, v)
      jac = jax.jacfwd(lambda v: capjax.capturability(c, v, feet).margin)(v)
      assert np.all(np.isfinite(np.asarray(jac)))
