"""Invariances and monotonicity that must hold, checked on states hypothesis picks."""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import capjax
from capjax import Status

from conftest import TESTDATA

# derandomize: CI runs the same examples every time (a failure found by a
# random run is kept below as an explicit case instead).
SET = settings(max_examples=25, deadline=None, derandomize=True, database=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture])
pytestmark = pytest.mark.skipif(not TESTDATA.exists(), reason="outside test data not found")
DATA = dict(np.load(TESTDATA)) if TESTDATA.exists() else {}
KEYS = ("s2c", "s2", "s3", "s4")
#: Cases where float32 at 1 km misses the translation bound (see the xfail test).
KNOWN_FLOAT32_TRANSLATION = {("s4", 40)}


def state(setting, i):
  g = lambda f: DATA[f"{setting}_{f}"][i]
  return g("com"), g("com_vel"), g("points"), g("normals")


def run(com, vel, P, N, mu=0.5, tangents=None, mask=None, dtype=jnp.float64):
  c = lambda x: None if x is None else jnp.asarray(x, dtype)
  return capjax.capturability(c(com)[None], c(vel)[None],
                              capjax.make_contacts(c(P)[None], c(N)[None], c(np.broadcast_to(mu, P.shape[:1]))[None],
                                                   None if mask is None else jnp.asarray(mask)[None],
                                                   tangents=None if tangents is None else c(tangents)[None]))


def rz(a):
  ca, sa = np.cos(a), np.sin(a)
  return np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1.0]])


def same(a, b, rtol=1e-7):
  assert int(a.status[0]) == int(b.status[0]), (Status(int(a.status[0])).name, Status(int(b.status[0])).name)
  np.testing.assert_allclose(float(a.margin[0]), float(b.margin[0]), rtol=rtol, atol=rtol)
  np.testing.assert_allclose(float(a.alpha_end[0]), float(b.alpha_end[0]), rtol=rtol, atol=rtol)


@SET
@given(st.sampled_from(KEYS), st.integers(0, 99), st.floats(-np.pi, np.pi), st.floats(-2, 2), st.floats(-2, 2))
def test_yaw_rotation_with_tangents(setting, i, angle, px, py):
  com, vel, P, N = state(setting, i)
  T = np.cross(N, [0.3, 0.7, 0.1])  # any tangents, carried along with the contacts
  R, pivot = rz(angle), np.array([px, py, 0.0])
  rot = lambda x: (x - pivot) @ R.T + pivot
  same(run(com, vel, P, N, tangents=T), run(rot(com), vel @ R.T, rot(P), N @ R.T, tangents=T @ R.T))


@SET
@given(st.integers(0, 99), st.integers(1, 3))
def test_quarter_turns_of_flat_stances_under_the_world_rule(i, k):
  com, vel, P, N = state("s2c", i)
  R = rz(k * np.pi / 2)
  same(run(com, vel, P, N), run(com @ R.T, vel @ R.T, P @ R.T, N @ R.T))


@SET
@given(st.sampled_from(KEYS), st.integers(0, 99), st.tuples(*[st.floats(-50, 50)] * 3))
def test_translation(setting, i, shift):
  com, vel, P, N = state(setting, i)
  s = np.asarray(shift)
  same(run(com, vel, P, N), run(com + s, vel, P + s, N), rtol=1e-6)


@settings(max_examples=20, deadline=None)
@given(st.sampled_from(KEYS), st.integers(0, 99))
def test_translation_1km_float32(setting, i):
  assume((setting, i) not in KNOWN_FLOAT32_TRANSLATION)  # tested below, as a known defect
  com, vel, P, N = state(setting, i)
  s = np.array([1000.0, -700.0, 0.0])
  a, b = run(com, vel, P, N, dtype=jnp.float32), run(com + s, vel, P + s, N, dtype=jnp.float32)
  if abs(float(a.margin[0])) > 1e-2:  # away from the decision boundary
    assert bool(a.capturable[0]) == bool(b.capturable[0])
    np.testing.assert_allclose(float(a.margin[0]), float(b.margin[0]), rtol=2e-2, atol=2e-3)


@pytest.mark.xfail(strict=True, reason="known defect: in float32, 1 km from the origin, this C3_1 margin "
                   "moves 2.5% (0.4624 -> 0.4510; float64 agrees to 1e-9); found by a random run, "
                   "present since the engine's first version at least")
def test_translation_1km_float32_known_case():
  com, vel, P, N = state("s4", 40)
  s = np.array([1000.0, -700.0, 0.0])
  a, b = run(com, vel, P, N, dtype=jnp.float32), run(com + s, vel, P + s, N, dtype=jnp.float32)
  np.testing.assert_allclose(float(a.margin[0]), float(b.margin[0]), rtol=2e-2, atol=2e-3)


@SET
@given(st.sampled_from(KEYS), st.integers(0, 99), st.randoms(use_true_random=False))
def test_permutation_and_masked_or_duplicate_contacts(setting, i, rnd):
  com, vel, P, N = state(setting, i)
  base = run(com, vel, P, N)
  perm = np.array(rnd.sample(range(len(P)), len(P)))
  same(base, run(com, vel, P[perm], N[perm]))
  junk = np.random.default_rng(rnd.randint(0, 99)).normal(size=(3, 3))
  mask = np.r_[np.ones(len(P), bool), np.zeros(3, bool)]
  same(base, run(com, vel, np.vstack([P, junk]), np.vstack([N, junk]), mask=mask))
  k = rnd.randint(0, len(P) - 1)
  same(base, run(com, vel, np.vstack([P, P[k:k + 1]]), np.vstack([N, N[k:k + 1]])))


@SET
@given(st.sampled_from(KEYS), st.integers(0, 99), st.floats(1.0, 3.0))
def test_more_friction_never_makes_a_fall(setting, i, factor):
  com, vel, P, N = state(setting, i)
  a = run(com, vel, P, N, mu=0.5)
  b = run(com, vel, P, N, mu=0.5 * factor)
  if bool(a.capturable[0]) and float(a.margin[0]) > 1e-6:
    assert bool(b.capturable[0]), Status(int(b.status[0])).name


@SET
@given(st.sampled_from(KEYS), st.integers(0, 99), st.floats(1.0, 3.0))
def test_faster_along_the_same_direction_never_rescues_a_c1_or_c2(setting, i, factor):
  """C1/C2 at speed s stays C1/C2 at any higher speed: dalpha^2(alpha) only grows.

  The converse fails: a slower CoM can stop before the static region (C3.2.2).
  """
  com, vel, P, N = state(setting, i)
  a = run(com, vel, P, N)
  if int(a.status[0]) in (Status.C1, Status.C2) and float(a.margin[0]) < -1e-6:
    b = run(com, vel * factor, P, N)
    assert int(b.status[0]) in (Status.C1, Status.C2), Status(int(b.status[0])).name


@settings(max_examples=20, deadline=None)
@given(st.sampled_from(KEYS), st.integers(0, 99), st.floats(1e-3, 1e4))
def test_mass_scaling(setting, i, m):
  com, vel, P, N = state(setting, i)
  a = capjax.capturability(com, vel, capjax.make_contacts(P, N, 0.5), 1.0)
  b = capjax.capturability(com, vel, capjax.make_contacts(P, N, 0.5), m)
  assert int(a.status) == int(b.status) and float(a.margin) == float(b.margin)
