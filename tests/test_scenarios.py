"""The random stances satisfy what they promise (checked with the oracle, not the engine)."""

import math

import jax
import numpy as np
import pytest

from capjax import scenarios
from capjax.reference import reference_static_equilibrium


@pytest.mark.parametrize("n_contacts,coplanar", [(2, True), (3, False)])
def test_random_multi_contact(n_contacts, coplanar):
  st = scenarios.random_multi_contact(jax.random.PRNGKey(7), 64, n_contacts, coplanar=coplanar, mu=0.5, mass=75.0)
  c = jax.tree_util.tree_map(np.asarray, st.contacts)
  assert c.points.shape == (64, 4 * n_contacts, 3) and c.mask.all() and c.tangents is None
  centers = c.points.reshape(64, n_contacts, 4, 3).mean(2)
  d = np.linalg.norm(centers[:, :, None] - centers[:, None], axis=-1) + np.eye(n_contacts) * 9
  assert d.min() >= scenarios.MIN_DISTANCE - 1e-9
  lo, hi = np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 0.0 if coplanar else 0.5])
  assert np.all(centers >= lo - 1e-9) and np.all(centers <= hi + 1e-9)
  # -g inside every contact's friction cone
  assert np.all(c.normals[..., 2] >= math.cos(math.atan(0.5)) - 1e-9)
  if coplanar:
    np.testing.assert_allclose(c.points[..., 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(c.normals, np.broadcast_to([0, 0, 1.0], c.normals.shape), atol=1e-12)
  # sole size: 0.2 x 0.14 m rectangles
  sole = c.points.reshape(64, n_contacts, 4, 3)
  np.testing.assert_allclose(np.linalg.norm(sole[:, :, 0] - sole[:, :, 2], axis=-1), math.hypot(0.2, 0.14), rtol=1e-9)
  com, vel = np.asarray(st.com), np.asarray(st.com_vel)
  assert np.all(np.abs(vel) <= 1.0)
  assert np.all(com[:, 2] >= c.points[..., 2].min(1) - 0.05 - 1e-9)
  assert np.all(com[:, 2] <= c.points[..., 2].max(1) + 1.5 + 1e-9)
  np.testing.assert_allclose(np.asarray(st.mass), 75.0)
  for i in range(64):
    assert reference_static_equilibrium(com[i], c.points[i], c.normals[i], c.mu[i]), i


def test_bad_arguments():
  with pytest.raises(ValueError):
    scenarios.random_multi_contact(jax.random.PRNGKey(0), 0, 2)


def test_static_check_compiles_once_per_stance_size():
  # Each batch shape of the engine costs a compilation (about 30 s on the 2-core CPU), so the sampler's
  # static check runs in chunks of one size whatever n; a stance size it has seen compiles nothing new.
  from capjax.capturability import _capturability_flat
  scenarios.random_multi_contact(jax.random.PRNGKey(1), 3, 2)
  before = _capturability_flat._cache_size()
  for n in (1, 10, scenarios._STATIC_CHUNK // 8 + 3):  # the last (515 x 8 > one chunk) is judged candidate by candidate
    st = scenarios.random_multi_contact(jax.random.PRNGKey(n), n, 2)
    assert st.com.shape == (n, 3)
  assert _capturability_flat._cache_size() == before
