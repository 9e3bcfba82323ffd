"""Friction-cone linearization and contact helpers."""

import jax.numpy as jnp
import numpy as np

import capjax
from capjax import cones
from capjax.reference import reference_generators


def test_generators_match_oracle_convention():
  rng = np.random.default_rng(0)
  n = rng.normal(size=(200, 3))
  n[:5] = [0, 1, 0]  # the tangent rule's fallback
  n[5:10] = [0, -1, 0]
  mu = rng.uniform(0.1, 1.2, 200)
  ours = np.asarray(cones.generators(capjax.make_contacts(np.zeros((200, 3)), n, mu)))
  np.testing.assert_allclose(ours, reference_generators(n, mu), atol=1e-12)
  # given tangents
  t = rng.normal(size=(200, 3))
  ours = np.asarray(cones.generators(capjax.make_contacts(np.zeros((200, 3)), n, mu, tangents=t)))
  np.testing.assert_allclose(ours, reference_generators(n, mu, tangents=t), atol=1e-12)


def test_generators_lie_on_the_cone():
  rng = np.random.default_rng(1)
  n = rng.normal(size=(50, 3))
  mu = rng.uniform(0.1, 1.0, 50)
  u = np.asarray(cones.generators(capjax.make_contacts(np.zeros((50, 3)), n, mu)))
  nh = n / np.linalg.norm(n, axis=1, keepdims=True)
  np.testing.assert_allclose(np.linalg.norm(u, axis=-1), 1.0, atol=1e-12)
  cos = np.einsum("kgi,ki->kg", u, nh)
  tan = np.sqrt(1 - cos ** 2) / cos
  np.testing.assert_allclose(tan, np.repeat(mu[:, None], 4, 1), rtol=1e-10)  # inscribed: edges touch the cone


def test_wrench_matrix_masks_and_moments():
  pts = np.array([[1.0, 0, 0], [0, 2.0, 0]])
  ct = capjax.make_contacts(pts, [[0, 0, 1.0]] * 2, 0.5, mask=[True, False])
  W = np.asarray(cones.wrench_matrix(ct, jnp.array([0.0, 0.0, 1.0])))
  assert W.shape == (6, 8)
  assert np.all(W[:, 4:] == 0)
  u = W[:3, :4]
  np.testing.assert_allclose(W[3:, :4], np.cross(np.array([1.0, 0, -1.0]), u.T).T, atol=1e-12)


def test_rectangle_contacts():
  rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # yaw 90 deg
  ct = capjax.rectangle_contacts(jnp.array([1.0, 2.0, 0.5]), rot, 0.1, 0.07, mu=0.7)
  p = np.asarray(ct.points)
  assert p.shape == (4, 3)
  np.testing.assert_allclose(p.mean(0), [1.0, 2.0, 0.5], atol=1e-12)
  np.testing.assert_allclose(np.ptp(p[:, 0]), 0.14, atol=1e-12)
  np.testing.assert_allclose(np.ptp(p[:, 1]), 0.2, atol=1e-12)
  np.testing.assert_allclose(np.asarray(ct.tangents), np.tile([0.0, 1, 0], (4, 1)), atol=1e-12)
  np.testing.assert_allclose(np.asarray(ct.mu), 0.7)
