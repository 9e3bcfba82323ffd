"""The capture-point baselines against the float64 SciPy reference."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import baselines, scenarios
from capjax.reference import (reference_capture_point, reference_convex_hull_margin,
                              reference_polygon_signed_distance)
from capjax.types import PolygonStatus

from conftest import SETTINGS
from _oracle import run_robustness, run_support_polygons


def _np(tree):
  return jax.tree_util.tree_map(np.asarray, tree)


def _stances(setting, n, seed):
  k, coplanar = SETTINGS[setting]
  return scenarios.random_multi_contact(jax.random.PRNGKey(seed), n, k, coplanar=coplanar)


def test_capture_point_matches_reference():
  s = _np(_stances("s3", 200, 0))
  cp = np.asarray(baselines.capture_point(s.com, s.com_vel, capjax.Contacts(*map(jnp.asarray, (
      s.contacts.points, s.contacts.normals, s.contacts.mu, s.contacts.mask)))))
  h = np.asarray(baselines.capture_height(s.com, s.contacts))
  assert np.all(np.isfinite(cp)) and (h <= 1e-2).any()  # below the floor: finite all the same
  for i in np.flatnonzero(h > 1e-2):
    ref = reference_capture_point(s.com[i], s.com_vel[i], s.contacts.points[i], s.contacts.mask[i])
    np.testing.assert_allclose(cp[i], ref, rtol=0, atol=1e-12)


def test_convex_hull_margin_matches_scipy_on_10000_stances():
  """Acceptance: 1e-9 in float64 on 10,000 random stances (2,500 per setting)."""
  worst = 0.0
  for seed, setting in enumerate(SETTINGS):
    s = _stances(setting, 2500, 10 + seed)
    # Spread the capture points around the stance so that both signs occur.
    vel = jax.random.uniform(jax.random.PRNGKey(seed), s.com_vel.shape, minval=-1.5, maxval=1.5)
    margin = np.asarray(baselines.capture_point_margin(s.com, vel, s.contacts))
    cp = np.asarray(baselines.capture_point(s.com, vel, s.contacts))
    pts, mask = np.asarray(s.contacts.points), np.asarray(s.contacts.mask)
    ref = np.array([reference_convex_hull_margin(cp[i], pts[i][mask[i], :2]) for i in range(len(cp))])
    assert (ref > 0).mean() > 0.1 and (ref < 0).mean() > 0.1
    worst = max(worst, float(np.max(np.abs(margin - ref))))
  assert worst <= 1e-9, worst


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_support_polygon_membership_matches_robustness_lp(setting):
  """Acceptance: membership vs the sign of the reference robustness LP, 10,000 points per setting."""
  n_stances, per = 100, 100
  s = _np(_stances(setting, n_stances, 20))
  poly = baselines.support_polygon(capjax.Contacts(*map(jnp.asarray, (
      s.contacts.points, s.contacts.normals, s.contacts.mu, s.contacts.mask))))
  assert np.all(np.asarray(poly.status) == PolygonStatus.OK)
  pts = s.contacts.points
  rng = np.random.default_rng(0)
  # Around the polygon itself, so that both answers are common.
  v = np.where(np.asarray(poly.mask)[..., None], np.asarray(poly.vertices), np.nan)
  lo, hi = np.nanmin(v, 1) - 0.1, np.nanmax(v, 1) + 0.1
  q = lo[:, None] + (hi - lo)[:, None] * rng.random((n_stances, per, 2))
  d = np.asarray(baselines.polygon_signed_distance(q, jax.tree_util.tree_map(lambda x: x[:, None], poly)))
  com = np.concatenate([q, np.ones(q.shape[:2] + (1,))], -1).reshape(-1, 3)
  rep = lambda x: np.repeat(x, per, axis=0)
  rob = run_robustness(com, rep(pts), rep(s.contacts.normals), rep(s.contacts.mu), rep(s.contacts.mask),
                       np.ones(len(com)))
  d = d.reshape(-1)
  # Points within the polygon's tolerance of the boundary have no reliable sign.
  sure = np.abs(d) > 1e-5 + np.repeat(np.asarray(poly.gap), per)
  assert sure.mean() > 0.99 and (d[sure] > 0).mean() > 0.2 and (d[sure] < 0).mean() > 0.2
  disagree = sure & ((d > 0) != (rob > 0))
  assert not disagree.any(), (np.flatnonzero(disagree)[:10], d[disagree][:10], rob[disagree][:10])


@pytest.mark.parametrize("setting", list(SETTINGS))
def test_support_polygon_distances_match_reference_polygon(setting):
  """Distances against the reference polygon (720 support LPs), and every vertex on the true boundary.

  Both polygons are inner approximations of the true region. Ours is within
  ``Polygon.gap`` (<= 1e-5 m) of it; the reference's fixed directions skip
  vertices whose normal cone is narrower than 0.5 degrees, which cuts corners
  of up to a millimetre. So ours must contain the reference's, exceed it by at
  most its corner cuts, and have every vertex on the boundary (robustness 0).
  """
  s = _np(_stances(setting, 12, 30))
  poly = _np(baselines.support_polygon(capjax.Contacts(*map(jnp.asarray, (
      s.contacts.points, s.contacts.normals, s.contacts.mu, s.contacts.mask)))))
  refs = run_support_polygons(s.contacts.points, s.contacts.normals, s.contacts.mu, s.contacts.mask)
  rng = np.random.default_rng(1)
  excess = 0.0
  for i, ref in enumerate(refs):
    lo, hi = ref.min(0) - 0.2, ref.max(0) + 0.2
    q = lo + (hi - lo) * rng.random((50, 2))
    d = np.asarray(baselines.polygon_signed_distance(q, jax.tree_util.tree_map(lambda x: x[i], poly)))
    dr = np.array([reference_polygon_signed_distance(p, ref) for p in q])
    assert np.all(d >= dr - 1e-6), float(np.min(d - dr))
    excess = max(excess, float(np.max(d - dr)))
  assert excess <= 2e-3, excess
  n = poly.count
  v = np.concatenate([poly.vertices, np.ones(poly.vertices.shape[:2] + (1,))], -1)
  sel = poly.mask
  rep = lambda x: np.repeat(x, n, axis=0)
  rob = run_robustness(v[sel], rep(s.contacts.points), rep(s.contacts.normals), rep(s.contacts.mu),
                       rep(s.contacts.mask), np.ones(int(n.sum())))
  assert np.max(np.abs(rob)) <= 1e-6, float(np.max(np.abs(rob)))


def test_coplanar_support_polygon_is_the_convex_hull():
  s = _stances("s2c", 200, 40)
  c = capjax.Contacts(points=s.contacts.points, normals=s.contacts.normals,
                      mu=jnp.ones_like(s.contacts.mu), mask=s.contacts.mask)
  sp, hull = baselines.support_polygon(c), baselines.convex_hull(c)
  q = jax.random.uniform(jax.random.PRNGKey(2), (200, 64, 2), minval=-0.8, maxval=0.8)
  at = lambda p: jax.tree_util.tree_map(lambda x: x[:, None], p)
  d_sp = np.asarray(baselines.polygon_signed_distance(q, at(sp)))
  d_hull = np.asarray(baselines.polygon_signed_distance(q, at(hull)))
  np.testing.assert_allclose(d_sp, d_hull, atol=1e-6)
  np.testing.assert_array_equal(np.asarray(sp.count), np.asarray(hull.count))


def test_robustness_matches_reference_values():
  s = _np(_stances("s4", 300, 50))
  rng = np.random.default_rng(3)
  com = s.com + np.concatenate([rng.normal(0, 0.15, (300, 2)), np.zeros((300, 1))], -1)
  value, status = baselines.static_equilibrium_robustness(com, capjax.Contacts(*map(jnp.asarray, (
      s.contacts.points, s.contacts.normals, s.contacts.mu, s.contacts.mask))), s.mass, with_status=True)
  ref = run_robustness(com, s.contacts.points, s.contacts.normals, s.contacts.mu, s.contacts.mask, s.mass)
  assert np.all(np.asarray(status) == 0)
  np.testing.assert_allclose(np.asarray(value), ref, rtol=1e-7, atol=1e-6)



@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_degenerate_stances_are_finite_and_documented(dtype):
  eye = jnp.eye(3, dtype=dtype)
  foot = capjax.rectangle_contacts(jnp.zeros(3, dtype), eye)
  masked = capjax.Contacts(points=foot.points, normals=foot.normals, mu=foot.mu, mask=jnp.zeros(4, bool))
  single = capjax.make_contacts(jnp.zeros((1, 3), dtype), eye[None, 2])
  # A hand on each of two facing walls: normals horizontal.
  walls = capjax.make_contacts(jnp.array([[0.3, 0.0, 1.0], [-0.3, 0.0, 1.0]], dtype),
                               jnp.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype))
  one_wall = capjax.make_contacts(jnp.array([[0.3, 0.0, 1.0]], dtype), jnp.array([[-1.0, 0.0, 0.0]], dtype))
  com, vel = jnp.array([0.0, 0.0, 0.8], dtype), jnp.array([0.1, 0.0, 0.0], dtype)
  for c in (masked, single, walls, one_wall):
    for region in baselines.REGIONS:
      m = baselines.capture_point_margin(com, vel, c, region)
      assert np.isfinite(float(m))
    r = baselines.static_equilibrium_robustness(com, c, 75.0)
    assert np.isfinite(float(r))
  # Documented values.
  assert float(baselines.capture_point_margin(com, vel, masked)) == -1e3
  assert int(baselines.convex_hull(masked).status) == PolygonStatus.EMPTY
  assert int(baselines.support_polygon(masked).status) == PolygonStatus.EMPTY
  assert float(baselines.static_equilibrium_robustness(com, masked, 75.0)) == pytest.approx(-75 * 9.81)
  hull = baselines.convex_hull(single)
  assert int(hull.count) == 1
  # One frictional point under the CoM's line: the region is that point.
  sp = baselines.support_polygon(single)
  assert int(sp.count) <= 2 and float(sp.gap) <= 1e-4
  cp = baselines.capture_point(com, vel, single)
  assert float(baselines.capture_point_margin(com, vel, single)) == pytest.approx(-float(jnp.linalg.norm(cp)))
  # A single wall cannot hold the robot up (mu = 0.5 < 1): no static region.
  assert int(baselines.support_polygon(one_wall).status) == PolygonStatus.EMPTY
  assert float(baselines.static_equilibrium_robustness(com, one_wall, 75.0)) < 0


def test_batching_broadcasts_one_stance_over_many_states():
  s = _stances("s2", 1, 60)
  c = jax.tree_util.tree_map(lambda x: x[0], s.contacts)
  com = jnp.broadcast_to(s.com[0], (5, 7, 3))
  vel = jax.random.uniform(jax.random.PRNGKey(0), (5, 7, 3), minval=-1, maxval=1)
  for region in baselines.REGIONS:
    m = baselines.capture_point_margin(com, vel, c, region)
    assert m.shape == (5, 7)
    flat = baselines.capture_point_margin(com.reshape(-1, 3), vel.reshape(-1, 3), c, region)
    np.testing.assert_allclose(np.asarray(m).reshape(-1), np.asarray(flat), atol=1e-12)
  assert baselines.static_equilibrium_robustness(com, c, 75.0).shape == (5, 7)


def test_jit_and_bad_region():
  s = _stances("s3", 8, 70)
  f = jax.jit(lambda com, vel, c: baselines.capture_point_margin(com, vel, c, "support_polygon"))
  assert np.all(np.isfinite(np.asarray(f(s.com, s.com_vel, s.contacts))))
  with pytest.raises(ValueError, match="region"):
    baselines.capture_point_margin(s.com, s.com_vel, s.contacts, "hull")
