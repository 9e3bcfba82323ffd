"""The engine against the float64 oracle, the outside test data, and its API contract."""

import collections
import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import Status, scenarios
from capjax.reference import reference_capturability

from conftest import N_RANDOM, SETTINGS
from _oracle import run_reference

# Oracle status names -> engine statuses.
NAMES = {
    "C1": Status.C1, "C2": Status.C2, "C3.1": Status.C3_1, "C3.2.1": Status.C3_2_1, "C3.2.2": Status.C3_2_2,
    "C3.3": Status.C3_3, "UNBOUNDED_DECELERATION": Status.UNBOUNDED_DECELERATION,
    "ZERO_VELOCITY": Status.ZERO_VELOCITY, "NO_STATIC_REGION": Status.NO_STATIC_REGION,
}
VALID = [s.value for s in NAMES.values()] + [Status.C3_3_CAPTURABLE, Status.C3_3_NOT_CAPTURABLE]


def _engine(state, dtype):
  c = state.contacts
  cast = lambda x: jnp.asarray(x, dtype)
  contacts = capjax.Contacts(points=cast(c.points), normals=cast(c.normals), mu=cast(c.mu), mask=c.mask)
  return jax.tree_util.tree_map(np.asarray, capjax.capturability(cast(state.com), cast(state.com_vel), contacts))


def _near_boundary(state, i, label, rel):
  """Does scaling the velocity of state i by 1 +- rel flip the oracle's label?"""
  c = state.contacts
  args = [np.asarray(x[i], np.float64) for x in (c.points, c.normals, c.mu)]
  for f in (1 - rel, 1 + rel):
    r = reference_capturability(np.asarray(state.com[i]), f * np.asarray(state.com_vel[i]), *args)
    if r.capturable != label:
      return True
  return False


@pytest.fixture(scope="module", params=list(SETTINGS))
def random_case(request):
  n_contacts, coplanar = SETTINGS[request.param]
  key = jax.random.PRNGKey(1000 + n_contacts + 10 * coplanar)
  state = scenarios.random_multi_contact(key, N_RANDOM, n_contacts, coplanar=coplanar)
  c = state.contacts
  ref = run_reference(state.com, state.com_vel, c.points, c.normals, c.mu)
  return request.param, state, ref


@pytest.mark.slow
@pytest.mark.parametrize("dtype,min_agree", [(jnp.float64, 0.999), (jnp.float32, 0.995)])
def test_agrees_with_reference(random_case, dtype, min_agree):
  name, state, ref = random_case
  res = _engine(state, dtype)
  n = len(ref["status"])
  # Every state gets a status of the algorithm and finite outputs.
  assert np.all(np.isin(res.status, VALID)), collections.Counter(res.status.tolist())
  for field in ("margin", "alpha_end", "dalpha_end", "stop_time", "final_com", "final_com_vel", "s_min", "s_max"):
    assert np.all(np.isfinite(getattr(res, field))), field
  # The oracle leaves C3.3 unhandled (not capturable); the engine settles some
  # of them by reversing the velocity: those are checked on their status only.
  c33 = ref["status"] == "C3.3"
  assert np.all(np.isin(res.status[c33], [Status.C3_3, Status.C3_3_CAPTURABLE, Status.C3_3_NOT_CAPTURABLE]))
  agree = (res.capturable == ref["capturable"]) | c33
  rate = agree.mean()
  bad = np.flatnonzero(~agree)
  # A disagreement is acceptable only on the decision boundary: a relative
  # change of the speed (1e-6 in float64) flips the oracle's own label.
  rel = 1e-6 if dtype == jnp.float64 else 1e-3
  off_boundary = [int(i) for i in bad if not _near_boundary(state, i, bool(ref["capturable"][i]), rel)]
  print(f"{name} {jnp.dtype(dtype).name}: label agreement {rate:.5f} ({len(bad)} of {n} differ, "
        f"{len(off_boundary)} away from the boundary)")
  assert rate >= min_agree, (name, rate, bad[:20])
  if dtype == jnp.float64:
    assert not off_boundary, f"disagreements away from the boundary: {off_boundary}"
    # Statuses and margins agree wherever the labels do.
    status_ref = np.array([NAMES[s] for s in ref["status"]])
    same = agree & ((res.status == status_ref) | c33)
    assert same.mean() >= min_agree, collections.Counter(zip(status_ref[~same].tolist(), res.status[~same].tolist()))
    fin = same & ~c33 & np.isfinite(ref["margin"])
    # The reference's margin is inf where the deceleration is unbounded: left out.
    ref_margin = np.where(fin, ref["margin"], 0.0)
    err = np.abs(res.margin - ref_margin) / np.maximum(np.abs(ref_margin), 1e-3)
    worst = np.argsort(-np.where(fin, err, 0))[:5]
    assert np.all(err[fin] <= 1e-6), [(int(i), res.margin[i], ref["margin"][i]) for i in worst]
    unb = same & (status_ref == Status.UNBOUNDED_DECELERATION)
    assert np.all(res.margin[unb] == capjax.Config().max_margin)
    same = same & ~c33
    end_err = np.abs(res.alpha_end - ref["alpha_end"])[same]
    assert np.all(end_err <= 1e-6 * np.maximum(1.0, np.abs(ref["alpha_end"][same])))


@pytest.mark.parametrize("setting", list(SETTINGS))
@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_outside_testdata(testdata, setting, dtype):
  """States labelled by an independent method (cdd cone + numerical integration)."""
  d = {k[len(setting) + 1:]: v for k, v in testdata.items() if k.startswith(setting + "_")}
  cast = lambda x: jnp.asarray(x, dtype)
  contacts = capjax.make_contacts(cast(d["points"]), cast(d["normals"]), cast(d["mu"])[:, None])
  res = jax.tree_util.tree_map(np.asarray, capjax.capturability(cast(d["com"]), cast(d["com_vel"]), contacts,
                                                                 cast(d["mass"])))
  case_to_status = {"C1": Status.C1, "C2": Status.C2, "C3.1": Status.C3_1, "C3.3": Status.C3_3,
                    "unbounded-decel": Status.UNBOUNDED_DECELERATION}
  expected = np.array([case_to_status[c] for c in d["case"]])
  c33 = d["case"] == "C3.3"
  assert np.all(np.isin(res.status[c33], [Status.C3_3, Status.C3_3_CAPTURABLE, Status.C3_3_NOT_CAPTURABLE]))
  match = (res.status == expected) | c33
  if dtype == jnp.float64:
    assert match.all(), [(int(i), d["case"][i], Status(res.status[i]).name) for i in np.flatnonzero(~match)]
  else:
    assert match.mean() >= 0.98
  labelled = d["label"] != "unhandled"
  assert np.mean((res.capturable == (d["label"] == "capturable"))[labelled]) >= (1.0 if dtype == jnp.float64 else 0.98)
  fin = match & ~c33 & np.isfinite(d["margin"])
  rtol = 1e-6 if dtype == jnp.float64 else 2e-3
  np.testing.assert_allclose(res.margin[fin], d["margin"][fin], rtol=rtol, atol=rtol * 1e-2)
  np.testing.assert_allclose(res.alpha_end[fin], d["alpha_end"][fin], rtol=rtol, atol=rtol * 1e-2)
  np.testing.assert_allclose(res.dalpha_end[fin], d["dalpha_end"][fin], rtol=rtol, atol=rtol * 1e-1)


# --- the flywheel (Config.angular_momentum_rate_max), beyond the paper -----------------------------------------


@pytest.mark.parametrize("setting,rate", [("s2c", 10.0), ("s2", 60.0), ("s3", 10.0), ("s4", 60.0)])
def test_flywheel_agrees_with_reference(setting, rate):
  # The engine adds the box of rates as 8 vertex columns and a convex-combination
  # row; the oracle as 3 box-bounded LP variables (and their dual norm in its
  # slope LP): two formulations of one model.
  n_contacts, coplanar = SETTINGS[setting]
  state = scenarios.random_multi_contact(jax.random.PRNGKey(2000 + n_contacts + 10 * coplanar), 500, n_contacts,
                                         coplanar=coplanar)
  c = state.contacts
  mass = 50.0
  plain = _engine(state, jnp.float64)
  # One rate per setting (each Config compiles anew); 10 and 60 N m on a 50 kg point mass.
  for rate in (rate,):
    cfg = capjax.Config(angular_momentum_rate_max=rate)
    res = jax.tree_util.tree_map(np.asarray, capjax.capturability(state.com, state.com_vel, c, mass, config=cfg))
    ref = run_reference(state.com, state.com_vel, c.points, c.normals, c.mu, mass=mass, angular_momentum_rate_max=rate)
    c33 = ref["status"] == "C3.3"
    assert np.all(np.isin(res.status[c33], [Status.C3_3, Status.C3_3_CAPTURABLE, Status.C3_3_NOT_CAPTURABLE]))
    status_ref = np.array([NAMES[s] for s in ref["status"]])
    same = (res.status == status_ref) & ~c33
    # Measured: every non-C3.3 state of the four settings has the oracle's status (and label).
    assert np.all(same | c33), collections.Counter(zip(status_ref[~same & ~c33].tolist(), res.status[~same & ~c33].tolist()))
    assert np.all((res.capturable == ref["capturable"])[~c33])
    fin = same & np.isfinite(ref["margin"])
    np.testing.assert_allclose(res.margin[fin], ref["margin"][fin], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(res.alpha_end[fin], ref["alpha_end"][fin], rtol=1e-6, atol=1e-9)
    for field in ("margin", "final_com", "stop_time"):
      assert np.all(np.isfinite(getattr(res, field)))
    # A flywheel only adds ways to stop: no state loses its label (C3.3
    # aside, settled by restarts), and the paper's margins do not drop.
    was = plain.capturable & ~np.isin(plain.status, [Status.C3_3_CAPTURABLE])
    assert np.all(res.capturable[was]), np.flatnonzero(was & ~res.capturable)[:10]
    assert res.capturable.sum() > plain.capturable.sum()
  if setting == "s3":  # a vanishing flywheel is the paper's model
    cfg = capjax.Config(angular_momentum_rate_max=1e-12)
    tiny = capjax.capturability(state.com, state.com_vel, c, mass, config=cfg)
    np.testing.assert_array_equal(np.asarray(tiny.status), plain.status)
    np.testing.assert_allclose(np.asarray(tiny.margin), plain.margin, rtol=1e-8, atol=1e-9)


def test_flywheel_gradients_are_finite_and_it_needs_the_mass():
  state = scenarios.random_multi_contact(jax.random.PRNGKey(3), 64, 3, coplanar=False)
  c = state.contacts
  cfg = capjax.Config(angular_momentum_rate_max=30.0)
  g = jax.grad(lambda v: jnp.sum(capjax.capturability(state.com, v, c, 40.0, config=cfg).margin))(state.com_vel)
  assert np.all(np.isfinite(np.asarray(g))) and np.any(np.asarray(g) != 0)
  with pytest.raises(ValueError, match="needs the mass"):
    capjax.capturability(state.com, state.com_vel, c, config=cfg)
  with pytest.raises(ValueError, match="angular_momentum_rate_max"):
    capjax.capturability(state.com, state.com_vel, c, 40.0, config=capjax.Config(angular_momentum_rate_max=-1.0))


@pytest.mark.parametrize("max_iterations", [120, 12])
def test_walk_start_loop_changes_no_result(monkeypatch, max_iterations):
  """The main walk's two-phase start in a loop of its own (XLA loops) takes the same steps as the one loop.

  Bitwise on every Result leaf, the MAX_ITERATIONS statuses of a low cap included (the start's handoff to
  the full body counts no iteration).
  """
  walk = importlib.import_module("capjax.walk")
  s = scenarios.random_multi_contact(jax.random.PRNGKey(11), 512, 2)
  config = capjax.Config(chunk_size=64, compact=4, max_iterations=max_iterations)
  run = lambda: jax.tree_util.tree_map(np.asarray, capjax.capturability(
      s.com, s.com_vel, s.contacts, s.mass, config=config))
  split = run()
  one_loop = walk.run_walk
  monkeypatch.setattr(walk, "run_walk", lambda *a, split=False, **k: one_loop(*a, **k))
  jax.clear_caches()  # the engine's jitted stages would otherwise keep the split program
  joined = run()
  jax.clear_caches()
  counts = collections.Counter(split.status.tolist())
  if max_iterations < 20:  # the cap ends some walks and not others
    assert 0 < counts[Status.MAX_ITERATIONS] < len(split.status)
  else:
    assert len(counts) >= 3
  for name, a in vars(split).items():
    np.testing.assert_array_equal(a, getattr(joined, name), err_msg=name)
