"""capjax.speed_margin: its sign against the engine's label, the ends of its search, derivatives, float32, bad input.

Compiled programs are few on purpose (the suite's time is mostly compilation):
every setting's stances are padded to 16 contact slots (masked), so one
float64 program judges all four settings at once (4 x 500 states), one
engine call checks the labels and both ends of the searches, one float32
program the float32 states, and one ``jit(vmap(value_and_grad))`` program
the derivatives against central differences.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax.speed_margin import SpeedMarginStatus, default_tol

TESTDATA = Path(__file__).resolve().parent / "data" / "capturability_cases.npz"
SETTINGS = ("s2c", "s2", "s3", "s4")
K = 16  # contact slots of every padded stance
PER_SETTING = 500
BAD = 3  # the first rows carry bad input: a NaN CoM, no active contact, a zero velocity


def _stances():
  """``(com, points, normals, mu, mask, setting)`` of every setting's stances, padded to ``K`` slots."""
  if TESTDATA.exists():
    data = np.load(TESTDATA)
    parts = [(data[f"{s}_com"], data[f"{s}_points"], data[f"{s}_normals"], data[f"{s}_mu"]) for s in SETTINGS]
  else:
    parts = []
    for i, (n, coplanar) in enumerate(((2, True), (2, False), (3, False), (4, False))):
      st = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(40 + i), 100, n, coplanar=coplanar)
      parts.append((np.asarray(st.com), np.asarray(st.contacts.points), np.asarray(st.contacts.normals),
                    np.asarray(st.contacts.mu)[:, 0]))
  out = {k: [] for k in ("com", "points", "normals", "mu", "mask", "setting")}
  for j, (com, points, normals, mu) in enumerate(parts):
    n, k = points.shape[:2]
    pad = lambda x: np.concatenate([x, np.repeat(x[:, :1], K - k, axis=1)], axis=1)
    out["com"].append(com)
    out["points"].append(pad(points))
    out["normals"].append(pad(normals))
    out["mu"].append(np.repeat(mu[:, None], K, axis=1))
    out["mask"].append(np.arange(K)[None, :].repeat(n, 0) < k)
    out["setting"].append(np.full(n, j))
  return {k: np.concatenate(v) for k, v in out.items()}


def _states(dtype=np.float64):
  """``PER_SETTING`` states per setting: the stances' static CoMs with random CoM velocities in ``[-1.5, 1.5]^3``."""
  st = _stances()
  rng = np.random.default_rng(7)
  idx = np.concatenate([rng.choice(np.flatnonzero(st["setting"] == j), PER_SETTING) for j in range(len(SETTINGS))])
  vel = rng.uniform(-1.5, 1.5, (idx.size, 3))
  com, mask = st["com"][idx].copy(), st["mask"][idx].copy()
  com[0, 0] = np.nan
  mask[1] = False
  vel[2] = 0.0
  contacts = capjax.Contacts(points=jnp.asarray(st["points"][idx], dtype),
                             normals=jnp.asarray(st["normals"][idx], dtype), mu=jnp.asarray(st["mu"][idx], dtype),
                             mask=jnp.asarray(mask))
  state = capjax.CentroidalState(com=jnp.asarray(com, dtype), com_vel=jnp.asarray(vel, dtype),
                                 mass=jnp.full(idx.size, 60.0, dtype), contacts=contacts)
  return state, st["setting"][idx]


def _labels(state, vels):
  """The engine's labels of ``state`` at each CoM velocity batch of ``vels`` (one call)."""
  n = state.com.shape[0]
  rep = lambda x: jnp.concatenate([x] * len(vels))
  res = capjax.capturability(rep(state.com), jnp.concatenate(vels), jax.tree_util.tree_map(rep, state.contacts),
                             rep(state.mass))
  return [np.asarray(res.capturable[i * n:(i + 1) * n]) for i in range(len(vels))], np.asarray(res.status[:n])


def _ends(state, r, tol):
  """The velocities ``(|v| + m) d`` and ``(|v| + m + tol) d`` (``v`` itself where ``m = 0``)."""
  v = state.com_vel
  u0 = jnp.linalg.norm(v, axis=-1)
  d = v / jnp.where(u0 > 0, u0, 1.0)[:, None]
  at = jnp.where((r.margin == 0)[:, None], v, jnp.maximum(u0 + r.margin, 0.0)[:, None] * d)
  past = (u0 + r.margin + tol)[:, None] * d
  return at, past


@pytest.fixture(scope="module")
def float64_run():
  state, setting = _states()
  r = jax.block_until_ready(capjax.speed_margin(state))
  at, past = _ends(state, r, default_tol(jnp.float64))
  (label, at_label, past_label), status = _labels(state, [state.com_vel, at, past])
  return state, setting, r, label, at_label, past_label, status


def test_sign_is_the_engine_label_on_every_setting(float64_run):
  _, setting, r, label, _, _, status = float64_run
  m, st = np.asarray(r.margin), np.asarray(r.status)
  assert np.all(np.isfinite(m))
  assert np.array_equal(np.asarray(r.capturable), label)
  ok = st[BAD:] != SpeedMarginStatus.MAX_STEPS
  assert ok.mean() > 0.995
  for j, name in enumerate(SETTINGS):
    sel = setting[BAD:] == j
    lab = label[BAD:][sel]
    assert 0.1 < lab.mean() < 0.9, name  # both labels are well represented
    assert np.array_equal(m[BAD:][sel] >= 0, lab), name
  # Cost: engine evaluations per state (the one at v included).
  assert np.asarray(r.n_evaluations)[BAD:].mean() <= 10.0


def test_bad_input_and_zero_velocity_get_a_status(float64_run):
  _, _, r, label, _, _, status = float64_run
  st, m = np.asarray(r.status), np.asarray(r.margin)
  assert st[0] == SpeedMarginStatus.INVALID_INPUT and st[1] == SpeedMarginStatus.NO_CONTACT  # NaN; airborne
  assert not r.capturable[0] and not r.capturable[1]
  assert st[2] == SpeedMarginStatus.ZERO_VELOCITY and bool(r.capturable[2]) == bool(label[2])
  assert np.all(m[:BAD] == 0) and not np.any(np.asarray(r.differentiable)[:BAD])


def test_search_ends_bracket_the_label_change(float64_run):
  state, _, r, _, at_label, past_label, _ = float64_run
  st = np.asarray(r.status)
  conv = st == SpeedMarginStatus.CONVERGED
  assert conv.sum() > 0.95 * conv.size
  # Capturable at |v| + m, not at |v| + m + tol (the search's tolerance).
  assert np.all(at_label[conv])
  assert np.mean(~past_label[conv]) > 0.999
  m = np.asarray(r.margin)
  none = st == SpeedMarginStatus.NOT_CAPTURABLE_ALONG_D
  np.testing.assert_allclose(m[none], -np.linalg.norm(np.asarray(state.com_vel)[none], axis=-1))
  assert np.all(np.asarray(r.margin)[st == SpeedMarginStatus.AT_CAP] == 20.0)


def test_float32_agrees_in_sign_with_float32_labels():
  state, _ = _states(np.float32)
  n = 512  # a part of the batch (every setting), the first rows (bad input) included
  state = jax.tree_util.tree_map(lambda x: x[np.r_[0:BAD, np.arange(BAD, 4 * PER_SETTING, 3)[:n - BAD]]], state)
  r = jax.block_until_ready(capjax.speed_margin(state, compact=False))
  assert r.margin.dtype == jnp.float32
  assert np.all(np.isfinite(np.asarray(r.margin)))
  label = np.asarray(capjax.capturability(state).capturable)
  assert np.array_equal(np.asarray(r.capturable), label)
  st = np.asarray(r.status)[BAD:]
  assert np.mean(st != SpeedMarginStatus.MAX_STEPS) > 0.99
  assert np.array_equal(np.asarray(r.margin)[BAD:] >= 0, label[BAD:])


def test_derivatives_match_central_differences_under_jit_and_vmap(float64_run):
  """``jit(vmap(value_and_grad))`` of the margin along one random direction in every input, against differences."""
  state, _, r, _, _, _, _ = float64_run
  conv = np.flatnonzero((np.asarray(r.status) == SpeedMarginStatus.CONVERGED) & np.asarray(r.differentiable))
  idx = np.random.default_rng(3).choice(conv[conv >= BAD], 24, replace=False)
  one = jax.tree_util.tree_map(lambda x: x[idx], state)
  rng = np.random.default_rng(4)
  dirs = {k: jnp.asarray(rng.normal(size=np.shape(x))) for k, x in
          (("com", one.com), ("com_vel", one.com_vel), ("points", one.contacts.points))}
  tol = 1e-11  # the margin's own error, well below the differences' step

  def margin(t, com, com_vel, points, normals, mu, mask, dc, dv, dp):
    k = capjax.Contacts(points=points + t * dp, normals=normals, mu=mu, mask=mask)
    res = capjax.speed_margin(com + t * dc, com_vel + t * dv, k, tol=tol, compact=False)
    return res.margin, res.status

  f = jax.jit(jax.vmap(jax.value_and_grad(margin, has_aux=True)))
  args = (one.com, one.com_vel, one.contacts.points, one.contacts.normals, one.contacts.mu, one.contacts.mask,
          dirs["com"], dirs["com_vel"], dirs["points"])
  h = 1e-6
  (m0, st0), g = f(jnp.zeros(24), *args)
  (mp, stp), _ = f(jnp.full(24, h), *args)
  (mm, stm), _ = f(jnp.full(24, -h), *args)
  fd = (np.asarray(mp) - np.asarray(mm)) / (2 * h)
  one_sided = (np.asarray(mp) - np.asarray(m0)) / h, (np.asarray(m0) - np.asarray(mm)) / h
  g = np.asarray(g)
  assert np.all(np.isfinite(g))
  # Away from kinks: the same end status on both sides and one-sided differences that agree.
  smooth = (np.asarray(stp) == np.asarray(st0)) & (np.asarray(stm) == np.asarray(st0)) & \
      (np.abs(one_sided[0] - one_sided[1]) <= 1e-3 * (1 + np.abs(fd)))
  assert smooth.sum() >= 18
  np.testing.assert_allclose(g[smooth], fd[smooth], rtol=1e-3, atol=1e-4)
