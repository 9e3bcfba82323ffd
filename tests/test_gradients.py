"""Derivatives of the margin, final_com and stop_time against central finite differences.

One random direction per state in com, com_vel, the contact points and the
mass at once: the forward-mode derivative along it must match the central
difference, and reverse mode must agree with forward mode. States whose
discrete path changes within the difference step (a breakpoint or case
boundary) are recognized by their status and by one-sided differences that
disagree, and are only checked for finiteness.

Normals and mu are checked the same way along directions that tilt each
contact surface as a whole (its four corners together). Where cones are
parallel (the four corners of a rectangle; with coplanar feet, all of them) the
LP optimum is often degenerate and the margin has a kink along directions that
tilt them apart (the one-sided derivatives differ): such states are
breakpoints, kept out like the others; see README, "Differentiability".
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import Status, scenarios

from conftest import SETTINGS

N_STATES = 500
EXACT = (Status.C1, Status.C2, Status.C3_1, Status.C3_2_1, Status.UNBOUNDED_DECELERATION, Status.ZERO_VELOCITY,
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


def _check_against_differences(f, x, d, candidates, h=1e-6):
  """jvp of margin / final_com / stop_time along ``d`` against central differences.

  States where ``candidates(status)`` holds, whose status is the same at
  ``x +- h d`` and whose one-sided differences agree (no kink within the step)
  are kept; on those the jvp must match to 1e-5 relative. Returns
  ``(status, kept, tangents)``.
  """
  res0 = f(x)[1]
  n = res0.status.shape[0]
  out0, tan = jax.jvp(lambda x: f(x)[0], (x,), (d,))
  shift = lambda s: jax.tree_util.tree_map(lambda a, b: a + s * b, x, d)
  (op, rp), (om, rm) = f(shift(h)), f(shift(-h))
  status = np.asarray(res0.status)
  kept = candidates(status) & (np.asarray(rp.status) == status) & (np.asarray(rm.status) == status)
  diff = lambda a, b, s: (np.asarray(a) - np.asarray(b)).reshape(n, -1) / s
  for name in ("margin", "final_com", "stop_time"):
    assert np.all(np.isfinite(np.asarray(tan[name]))), name
    c, fwd, bwd = diff(op[name], om[name], 2 * h), diff(op[name], out0[name], h), diff(out0[name], om[name], h)
    # A kink of size |fwd - bwd| puts the central difference |fwd - bwd| / 2 off
    # each one-sided derivative, so the kink filter must be tighter than twice
    # the accuracy bar below (a 4e-5 kink in a tilt of coplanar cones once
    # passed a 1e-4 filter and failed the 1e-5 bar).
    kept &= np.all(np.abs(fwd - bwd) <= 1e-5 * (1 + np.abs(c)), axis=1)
  for name in ("margin", "final_com", "stop_time"):
    t = np.asarray(tan[name]).reshape(n, -1)[kept]
    c = diff(op[name], om[name], 2 * h)[kept]
    err = np.abs(t - c) / np.maximum(1.0, np.abs(c))
    assert err.size == 0 or err.max() <= 1e-5, (name, float(err.max()), np.flatnonzero(kept)[np.argmax(err.max(1))])
  return status, kept, tan


SMOOTH_INPUTS = ("com", "com_vel", "points", "mass")


def _direction(x, key, inputs=SMOOTH_INPUTS):
  keys = jax.random.split(key, len(x))
  scale = dict(com=0.05, com_vel=0.2, points=0.02, normals=0.2, mu=0.05, mass=5.0)
  return {k: (scale[k] if k in inputs else 0.0) * jax.random.normal(kk, v.shape, v.dtype)
          for (k, v), kk in zip(sorted(x.items()), keys)}


def _rigid(d, points_per_contact=4):
  """``d`` with the normals' and mu's tangents of each contact's first corner copied to its other corners."""
  def per_contact(t):
    lead = t.reshape(t.shape[0], -1, points_per_contact, *t.shape[2:])[:, :, :1]
    return jnp.broadcast_to(lead, lead.shape[:2] + (points_per_contact,) + lead.shape[3:]).reshape(t.shape)
  return dict(d, normals=per_contact(d["normals"]), mu=per_contact(d["mu"]))


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_directional_derivatives_match_central_differences(setting):
  k, coplanar = SETTINGS[setting]
  state = scenarios.random_multi_contact(jax.random.PRNGKey(7), N_STATES, k, coplanar=coplanar)
  x = _inputs(state)
  f = _fn(state.contacts.mask)
  d = _direction(x, jax.random.PRNGKey(8))
  status, kept, tan = _check_against_differences(f, x, d, lambda status: np.isin(status, EXACT))
  assert kept.mean() > 0.9, (kept.mean(), np.bincount(status[~kept]))
  # Reverse mode agrees with forward mode: <grad of w . margin, d> = w . jvp.
  w = jax.random.normal(jax.random.PRNGKey(9), (N_STATES,))
  g = jax.grad(lambda x: jnp.sum(w * f(x)[0]["margin"]))(x)
  lhs = sum(float(jnp.sum(g[key] * d[key])) for key in x)
  rhs = float(jnp.sum(w * tan["margin"]))
  assert abs(lhs - rhs) <= 1e-8 * (1 + abs(rhs)), (lhs, rhs)
  # Normals and mu, one direction per contact surface (its 4 corners tilt and
  # change friction together): the same check. With coplanar feet every cone
  # is parallel to every other, and the margin then has a kink along most
  # directions that tilt them apart (module docstring): fewer states are kept.
  dn = _rigid(_direction(x, jax.random.PRNGKey(10), inputs=("normals", "mu")))
  _, kept_n, tan_n = _check_against_differences(f, x, dn, lambda status: np.isin(status, EXACT))
  assert kept_n.mean() > (0.65 if coplanar else 0.9), kept_n.mean()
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


def _pushed_towards_support(setting, n, seed):
  """States whose CoM starts outside its support, moving towards it: many C3.2 (Algorithm 2) cases."""
  k, coplanar = SETTINGS[setting]
  state = scenarios.random_multi_contact(jax.random.PRNGKey(seed), n, k, coplanar=coplanar)
  rng = np.random.default_rng(seed)
  d = rng.normal(size=(n, 3))
  d[:, 2] *= 0.2
  d /= np.linalg.norm(d, axis=1, keepdims=True)
  com = state.com - rng.uniform(0.05, 0.4, (n, 1)) * d
  vel = d * rng.uniform(0.3, 3.0, (n, 1))
  return capjax.CentroidalState(com=jnp.asarray(com), com_vel=jnp.asarray(vel), mass=state.mass, contacts=state.contacts)


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_c32_derivatives_match_central_differences(setting):
  # C3.2.1's margin -ddalpha_min(s_min) and Algorithm 2's walk (C3.2.2, and C2
  # reached walking back) differentiate through s_min's basis and the replayed walk.
  n = 2000
  state = _pushed_towards_support(setting, n, seed=11)
  x = _inputs(state)
  f = _fn(state.contacts.mask)
  d = _direction(x, jax.random.PRNGKey(12))
  back = lambda status: (np.isin(status, (Status.C3_2_1, Status.C3_2_2))
                         | (status == Status.C2) & (np.asarray(f(x)[1].s_min) != 0))
  status, kept, tan = _check_against_differences(f, x, d, back)
  assert np.sum(status == Status.C3_2_1) >= 50, np.bincount(status)
  assert kept.sum() >= 0.9 * back(status).sum(), (kept.sum(), back(status).sum())
  # Reverse mode agrees with forward mode through the C3.2 recomputation.
  w = jax.random.normal(jax.random.PRNGKey(13), (n,))
  g = jax.grad(lambda x: jnp.sum(w * f(x)[0]["margin"]))(x)
  lhs = sum(float(jnp.sum(g[key] * d[key])) for key in x)
  rhs = float(jnp.sum(w * tan["margin"]))
  assert abs(lhs - rhs) <= 1e-8 * (1 + abs(rhs)), (lhs, rhs)
  # the margin of C3.2.1 really moves (its derivative is not the old zero)
  c321 = kept & (status == Status.C3_2_1)
  assert np.mean(np.abs(np.asarray(tan["margin"])[c321]) > 1e-6) > 0.9


def _hanging(n, seed):
  """States hanging from a ledge above the CoM, swung sideways: most stop beyond the static interval (C3.3)."""
  rng = np.random.default_rng(seed)
  half = rng.uniform(0.05, 0.25, (n, 1, 2))
  corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1.0]])
  points = np.concatenate([corners * half, np.repeat(rng.uniform(0.6, 1.4, (n, 1, 1)), 4, 1)], -1)
  tilt = np.concatenate([0.1 * rng.normal(size=(n, 2)), np.ones((n, 1))], 1)
  normals = np.repeat((tilt / np.linalg.norm(tilt, axis=1, keepdims=True))[:, None], 4, 1)
  mu = np.repeat(rng.uniform(0.4, 1.0, (n, 1)), 4, 1)
  com = np.concatenate([rng.uniform(-0.05, 0.05, (n, 2)), np.zeros((n, 1))], 1)
  angle, speed = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.3, 2.5, n)
  vel = np.stack([np.cos(angle) * speed, np.sin(angle) * speed, 0.1 * rng.normal(size=n)], 1)
  contacts = capjax.Contacts(jnp.asarray(points), jnp.asarray(normals), jnp.asarray(mu), jnp.ones((n, 4), bool))
  return capjax.CentroidalState(com=jnp.asarray(com), com_vel=jnp.asarray(vel), mass=jnp.full(n, 50.0),
                                contacts=contacts)


def test_c33_restart_derivatives_match_central_differences():
  # The C3.3 restarts start at rest where the main walk stopped: their
  # derivatives chain the restart's replayed walk onto the main walk's.
  n = 500
  state = _hanging(n, seed=0)
  x = _inputs(state)
  f = _fn(state.contacts.mask)
  d = _direction(x, jax.random.PRNGKey(1))
  rev = lambda status: np.isin(status, (Status.C3_3_CAPTURABLE, Status.C3_3_NOT_CAPTURABLE))
  status, kept, tan = _check_against_differences(f, x, d, rev)
  assert np.sum(status == Status.C3_3_CAPTURABLE) >= 150, np.bincount(status)
  assert kept.sum() >= 0.9 * rev(status).sum(), (kept.sum(), rev(status).sum())
  settled = kept & (status == Status.C3_3_CAPTURABLE)
  assert np.mean(np.abs(np.asarray(tan["margin"])[settled]) > 1e-6) > 0.9  # not the old zero
  w = jax.random.normal(jax.random.PRNGKey(2), (n,))
  g = jax.grad(lambda x: jnp.sum(w * f(x)[0]["margin"]))(x)
  lhs = sum(float(jnp.sum(g[key] * d[key])) for key in x)
  rhs = float(jnp.sum(w * tan["margin"]))
  assert abs(lhs - rhs) <= 1e-8 * (1 + abs(rhs)), (lhs, rhs)


def test_c33_margin_derivative_closed_form():
  """Hanging from a ledge 1 m up with mu = 1 (test_scenes): margin g (a - 0.1), a = -0.1 + sqrt(0.01 + d^2 / g)."""
  g_ = 9.81
  ledge = capjax.make_contacts(jnp.array([[-0.1, -0.1, 1.0], [0.1, -0.1, 1.0], [0.1, 0.1, 1.0], [-0.1, 0.1, 1.0]]),
                               jnp.tile(jnp.array([0.0, 0.0, 1.0]), (4, 1)), 1.0)
  res = lambda d: capjax.capturability(jnp.zeros(3), jnp.array([d, 0.0, 0.0]), ledge)
  assert int(res(1.0).status) == Status.C3_3_CAPTURABLE
  root = np.sqrt(0.01 + 1.0 / g_)
  # Jitted: this file's process crashed twice inside XLA's CPU compiler on the
  # eager (op-by-op) transpose of the second of these gradients, never alone.
  both = jax.jit(jax.jacfwd(lambda d: jnp.stack([res(d).margin, res(d).final_com[0]])))
  d_margin, d_final_x = map(float, both(1.0))
  np.testing.assert_allclose(d_margin, 1.0 / root, rtol=1e-9)
  # final x = 0.2 - a
  np.testing.assert_allclose(d_final_x, -1.0 / (g_ * root), rtol=1e-9)
  # reverse mode gives the same
  np.testing.assert_allclose(float(jax.jit(jax.grad(lambda d: res(d).margin))(1.0)), d_margin, rtol=1e-12)
