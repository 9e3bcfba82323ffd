"""The public API's contract: shapes, transformations, dtypes, statuses for bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import Status
from capjax.capturability import _capturability_flat


def _data(testdata, s="s3", n=100):
  d = {k[len(s) + 1:]: v[:n] for k, v in testdata.items() if k.startswith(s + "_")}
  return d, capjax.make_contacts(d["points"], d["normals"], d["mu"][:, None])


def test_centroidal_state_and_broadcasting(testdata):
  d, ct = _data(testdata)
  ref = capjax.capturability(d["com"], d["com_vel"], ct, d["mass"])
  st = capjax.CentroidalState(com=jnp.asarray(d["com"]), com_vel=jnp.asarray(d["com_vel"]), mass=jnp.asarray(d["mass"]),
                              contacts=ct)
  np.testing.assert_array_equal(capjax.capturability(st).status, ref.status)
  # One stance, many velocities: contacts broadcast against the batch.
  one = jax.tree_util.tree_map(lambda x: x[0], ct)
  vels = jnp.asarray(d["com_vel"])
  res = capjax.capturability(jnp.asarray(d["com"][0]), vels, one)
  assert res.status.shape == (100,)
  alone = capjax.capturability(jnp.asarray(d["com"][:1]).repeat(100, 0), vels,
                               jax.tree_util.tree_map(lambda x: jnp.repeat(x[:1], 100, 0), ct))
  np.testing.assert_array_equal(res.status, alone.status)
  np.testing.assert_allclose(res.margin, alone.margin, rtol=1e-12)
  # Leading dims are kept.
  r2 = capjax.capturability(jnp.asarray(d["com"]).reshape(10, 10, 3), vels.reshape(10, 10, 3),
                            jax.tree_util.tree_map(lambda x: x.reshape((10, 10) + x.shape[1:]), ct))
  assert r2.margin.shape == (10, 10) and r2.final_com.shape == (10, 10, 3)
  np.testing.assert_array_equal(r2.status.reshape(-1), ref.status)


def test_user_jit_and_vmap(testdata):
  d, ct = _data(testdata, n=20)
  ref = capjax.capturability(d["com"], d["com_vel"], ct)
  f = jax.jit(lambda c, v, k: capjax.capturability(c, v, k).margin)
  np.testing.assert_allclose(f(d["com"], d["com_vel"], ct), ref.margin, rtol=1e-12)
  g = jax.vmap(lambda c, v, k: capjax.capturability(c, v, k).margin)
  np.testing.assert_allclose(g(jnp.asarray(d["com"]), jnp.asarray(d["com_vel"]), ct), ref.margin, rtol=1e-12)


def test_one_compilation_per_shape(testdata):
  d, ct = _data(testdata, n=64)
  cfg = capjax.Config(max_iterations=119)  # a config no other test uses: a fresh cache entry
  before = _capturability_flat._cache_size()
  capjax.capturability(d["com"], d["com_vel"], ct, config=cfg)
  capjax.capturability(d["com"] + 0.01, d["com_vel"] * 0.5, ct, config=cfg)
  capjax.capturability(d["com"][::-1].copy(), d["com_vel"], ct, config=cfg)
  # Other leading dims, a broadcast stance, a mass: the same 64 states for the engine, the same program.
  capjax.capturability(d["com"].reshape(8, 8, 3), d["com_vel"].reshape(8, 8, 3),
                       jax.tree_util.tree_map(lambda x: x.reshape((8, 8) + x.shape[1:]), ct), config=cfg)
  capjax.capturability(d["com"][0], d["com_vel"], jax.tree_util.tree_map(lambda x: x[0], ct), d["mass"], config=cfg)
  assert _capturability_flat._cache_size() == before + 1


@pytest.mark.parametrize("shift", [[1000.0, -500.0, 3.0], [0.0, 1000.0, 0.0]])
def test_far_from_origin_float32(testdata, shift):
  """Moments are taken about the CoM, so 1 km away float32 still holds."""
  d, _ = _data(testdata)
  f32 = lambda x: jnp.asarray(x, jnp.float32)
  near = capjax.capturability(f32(d["com"]), f32(d["com_vel"]), capjax.make_contacts(f32(d["points"]), f32(d["normals"]), 0.5))
  sh = np.asarray(shift)
  far = capjax.capturability(f32(d["com"] + sh), f32(d["com_vel"]),
                             capjax.make_contacts(f32(d["points"] + sh), f32(d["normals"]), 0.5))
  assert np.mean(np.asarray(near.status) == np.asarray(far.status)) >= 0.98
  same = np.asarray(near.status) == np.asarray(far.status)
  np.testing.assert_allclose(np.asarray(far.margin)[same], np.asarray(near.margin)[same], rtol=2e-2, atol=2e-2)


def test_mass_does_not_matter(testdata):
  d, ct = _data(testdata)
  a = capjax.capturability(d["com"], d["com_vel"], ct, 1.0)
  b = capjax.capturability(d["com"], d["com_vel"], ct, 1e4)
  np.testing.assert_array_equal(a.status, b.status)
  np.testing.assert_array_equal(a.margin, b.margin)


def test_masked_contacts_are_ignored(testdata):
  d, ct = _data(testdata, "s2")
  base = capjax.capturability(d["com"], d["com_vel"], ct)
  rng = np.random.default_rng(0)
  junk = capjax.Contacts(points=jnp.asarray(rng.normal(size=(100, 4, 3))), normals=jnp.asarray(rng.normal(size=(100, 4, 3))),
                         mu=jnp.full((100, 4), 0.9), mask=jnp.zeros((100, 4), bool))
  res = capjax.capturability(d["com"], d["com_vel"], capjax.concat_contacts(ct, junk))
  np.testing.assert_array_equal(res.status, base.status)
  np.testing.assert_allclose(res.margin, base.margin, rtol=1e-9, atol=1e-12)


def test_invalid_input_gets_a_status(testdata):
  d, ct = _data(testdata, n=10)
  com = np.array(d["com"])
  vel = np.array(d["com_vel"])
  mu = np.full((10, ct.capacity), 0.5)
  mask = np.ones((10, ct.capacity), bool)
  com[1, 0] = np.nan
  vel[2, 2] = np.inf
  mu[3, 0] = 0.0
  mask[4] = False
  res = capjax.capturability(com, vel, capjax.make_contacts(ct.points, ct.normals, mu, mask))
  st = np.asarray(res.status)
  assert list(st[1:5]) == [Status.INVALID_INPUT] * 3 + [Status.NO_CONTACT]  # mask[4]: airborne
  assert not np.any(np.asarray(res.capturable)[1:5])
  for f in jax.tree_util.tree_leaves(res):
    assert np.all(np.isfinite(np.asarray(f)))
  good = capjax.capturability(d["com"], d["com_vel"], ct)
  keep = np.r_[0, 5:10]
  np.testing.assert_array_equal(st[keep], np.asarray(good.status)[keep])


def test_iteration_cap_reports_max_iterations(testdata):
  d, ct = _data(testdata, n=50)
  res = capjax.capturability(d["com"], d["com_vel"], ct, config=capjax.Config(max_iterations=5))
  st = np.asarray(res.status)
  assert np.any(st == Status.MAX_ITERATIONS)
  assert not np.any(np.asarray(res.capturable)[st == Status.MAX_ITERATIONS])
  full = capjax.capturability(d["com"], d["com_vel"], ct)
  done = st != Status.MAX_ITERATIONS
  np.testing.assert_array_equal(st[done], np.asarray(full.status)[done])


@pytest.mark.parametrize("s", ["s2c", "s3"])
def test_grad_of_margin_matches_finite_differences(testdata, s):
  d, ct = _data(testdata, s, n=40)
  com, vel, pts = map(jnp.asarray, (d["com"], d["com_vel"], d["points"]))
  f = lambda c, v, p: capjax.capturability(c, v, capjax.make_contacts(p, ct.normals, 0.5)).margin
  res = capjax.capturability(com, vel, ct)
  gc, gv, gp = jax.grad(lambda c, v, p: f(c, v, p).sum(), argnums=(0, 1, 2))(com, vel, pts)
  for g in (gv, gc, gp):
    assert np.all(np.isfinite(np.asarray(g)))
  main = np.isin(np.asarray(res.status), [Status.C1, Status.C2, Status.C3_1])
  h = 1e-6
  checked = 0
  for i in np.flatnonzero(main)[:15]:
    for k in range(3):
      e = jnp.zeros_like(vel).at[i, k].set(h)
      fd = (f(com, vel + e, pts)[i] - f(com, vel - e, pts)[i]) / (2 * h)
      assert abs(fd - gv[i, k]) <= 1e-5 * max(1.0, abs(fd)), (i, k, float(fd), float(gv[i, k]))
      e = jnp.zeros_like(com).at[i, k].set(h)
      fd = (f(com + e, vel, pts)[i] - f(com - e, vel, pts)[i]) / (2 * h)
      assert abs(fd - gc[i, k]) <= 1e-5 * max(1.0, abs(fd)), (i, k, float(fd), float(gc[i, k]))
      checked += 1
  assert checked >= 30


def test_empty_batch_and_no_contact_slots():
  feet = capjax.rectangle_contacts(jnp.zeros(3), jnp.eye(3))
  empty = jax.tree_util.tree_map(lambda x: jnp.zeros((0,) + x.shape, x.dtype), feet)
  r = capjax.capturability(jnp.zeros((0, 3)), jnp.zeros((0, 3)), empty)
  assert r.margin.shape == (0,) and r.final_com.shape == (0, 3) and r.status.shape == (0,)
  assert capjax.capturability(jnp.zeros((2, 0, 3)), jnp.zeros((2, 0, 3)), feet).margin.shape == (2, 0)
  with pytest.raises(ValueError, match="at least one point"):
    capjax.capturability(jnp.zeros(3), jnp.zeros(3), capjax.make_contacts(jnp.zeros((0, 3)), jnp.zeros((0, 3)), 0.5))


def test_inputs_of_any_array_kind_give_one_result(testdata):
  # The boundary only reads dtypes and shapes and runs no eager jnp op. NumPy arrays, jax
  # arrays and nested lists of the same numbers give the same result, and the result's dtype follows com
  # (integers become the default float).
  d, ct = _data(testdata, n=8)
  ref = capjax.capturability(jnp.asarray(d["com"]), jnp.asarray(d["com_vel"]), ct, jnp.asarray(d["mass"]))
  as_np = jax.tree_util.tree_map(np.asarray, ct)
  as_list = jax.tree_util.tree_map(lambda x: np.asarray(x).tolist(), ct)
  for com, vel, c, m in ((d["com"], d["com_vel"], as_np, d["mass"]),
                         (d["com"].tolist(), d["com_vel"].tolist(), as_list, d["mass"].tolist())):
    r = capjax.capturability(com, vel, c, m, gravity=[0.0, 0.0, -9.81])
    assert r.margin.dtype == jnp.float64
    np.testing.assert_array_equal(r.status, ref.status)
    np.testing.assert_array_equal(r.margin, ref.margin)
  r32 = capjax.capturability(d["com"].astype(np.float32), d["com_vel"], ct)
  assert r32.margin.dtype == jnp.float32 and r32.final_com.dtype == jnp.float32
  integer = capjax.capturability(np.zeros((2, 3), np.int32), np.zeros((2, 3), np.int32),
                                 jax.tree_util.tree_map(lambda x: x[:2], ct))
  assert integer.margin.dtype == jnp.float64 and np.all(np.isfinite(integer.margin))
