"""Hand-made scenes with closed-form answers, one or more per status of the decision tree.

Each runs through the engine (float64 and float32) and the oracle; the closed
forms pin both to the physics, not only to each other.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import Status
from capjax.reference import reference_capturability

G = 9.81
NAMES = {"C1": Status.C1, "C2": Status.C2, "C3.1": Status.C3_1, "C3.2.1": Status.C3_2_1, "C3.2.2": Status.C3_2_2,
         "C3.3": Status.C3_3, "UNBOUNDED_DECELERATION": Status.UNBOUNDED_DECELERATION,
         "ZERO_VELOCITY": Status.ZERO_VELOCITY, "NO_STATIC_REGION": Status.NO_STATIC_REGION}


def rect(x1, x2, y1, y2, z=0.0, n=(0.0, 0.0, 1.0)):
  P = np.array([[x1, y1, z], [x2, y1, z], [x2, y2, z], [x1, y2, z]], float)
  return P, np.tile(np.asarray(n, float), (4, 1))


def two_feet():
  P1, N1 = rect(-0.1, 0.1, 0.05, 0.19)
  P2, N2 = rect(-0.1, 0.1, -0.19, -0.05)
  return np.vstack([P1, P2]), np.vstack([N1, N2])


def tilted_foot():
  th = math.radians(30.0)
  return rect(0.0, 0.6, -0.07, 0.07, n=(-math.sin(th), 0.0, math.cos(th)))


FOOT = rect(0.0, 0.2, -0.07, 0.07)
LEDGE = rect(-0.1, 0.1, -0.1, 0.1, z=1.0)
CEILING = rect(-0.1, 0.1, -0.1, 0.1, z=2.0, n=(0.0, 0.0, -1.0))

# (name, com, com_vel, (points, normals), mu, expected status, closed-form (alpha_end, margin) or None)
SCENES = [
    ("lipm_c1", [0.1, 0, 1], [0.5, 0, 0], FOOT, 1.0, "C1", (0.1, -math.sqrt(0.25 - G * 0.01))),
    ("lipm_c31", [0.1, 0, 1], [0.2, 0, 0], FOOT, 1.0, "C3.1",
     (0.1 - math.sqrt(0.01 - 0.04 / G), G * math.sqrt(0.01 - 0.04 / G))),
    ("c321", [-0.1, 0, 1], [0.5, 0, 0], FOOT, 1.0, "C3.2.1", (0.1, G * 0.2)),
    ("c322", [-0.1, 0, 1], [0.2, 0, 0], FOOT, 1.0, "C3.2.2", (0.1 - math.sqrt(0.01 - 0.04 / G), 0.0)),
    ("unbounded", [0, 0, 0.9], [0, 0, -0.5], two_feet(), 0.5, "UNBOUNDED_DECELERATION", (0.0, None)),
    ("straight_up", [0, 0, 0.9], [0, 0, 0.5], two_feet(), 0.5, "C3.1", (0.25 / (2 * G), G)),
    ("c2_start", [0.1, 0.5, 1], [0.3, 0, 0], FOOT, 0.5, "C2", (0.0, -0.3)),
    ("c2_right_end", [0.1, 0, 1], [2.0, 0, 0], tilted_foot(), 0.5, "C2", None),
    ("no_static", [0.1, 0, 1], [1.0, 0, 0], tilted_foot(), 0.5, "NO_STATIC_REGION", None),
    ("ceiling", [0, 0, 1], [0, 0, 0.3], CEILING, 0.5, "NO_STATIC_REGION", None),
    ("c33_hanging", [0, 0, 0], [1.0, 0, 0], LEDGE, 0.5, "C3.3", (-0.1 + math.sqrt(0.01 + 1.0 / G), 0.0)),
    ("hanging_c31", [0, 0, 0], [0.2, 0, 0], LEDGE, 0.5, "C3.1", None),
    ("zero_vel_static", [0.1, 0, 1], [0, 0, 0], FOOT, 0.5, "ZERO_VELOCITY", (0.0, 0.0)),
    ("zero_vel_falling", [0.3, 0, 1], [0, 0, 0], FOOT, 0.5, "ZERO_VELOCITY", (0.0, 0.0)),
]


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("scene", SCENES, ids=[s[0] for s in SCENES])
def test_scene(scene, dtype):
  name, com, vel, (P, N), mu, expected, closed = scene
  ref = reference_capturability(np.array(com, float), np.array(vel, float), P, N, mu)
  assert ref.status == expected, (name, ref.status)
  c = jnp.asarray
  res = capjax.capturability(c(com, dtype), c(vel, dtype), capjax.make_contacts(c(P, dtype), c(N, dtype), mu))
  if expected == "C3.3":
    # The oracle stops at C3.3; the engine restarts with the velocity reversed.
    # The hanging swing settles on its 2nd restart (a swing from rest to rest
    # that, before the closed-form stop from rest was fixed, ran past its stop).
    assert int(res.status) == Status.C3_3_CAPTURABLE, (name, Status(int(res.status)).name)
    assert bool(res.capturable) and float(res.margin) > 0
    assert np.all(np.isfinite(np.asarray(res.final_com)))
    return
  assert int(res.status) == NAMES[expected], (name, Status(int(res.status)).name)
  assert bool(res.capturable) == ref.capturable
  tol = 1e-9 if dtype == jnp.float64 else 2e-4
  margin_ref = capjax.Config().max_margin if math.isinf(ref.margin) else ref.margin
  np.testing.assert_allclose(float(res.margin), margin_ref, rtol=tol, atol=tol)
  np.testing.assert_allclose(float(res.alpha_end), ref.alpha_end, rtol=tol, atol=tol)
  if expected not in ("C3.2.1", "C3.2.2", "ZERO_VELOCITY"):
    np.testing.assert_allclose(float(res.stop_time), ref.stop_time, rtol=10 * tol, atol=tol)
  if closed is not None:
    alpha_end, margin = closed
    np.testing.assert_allclose(float(res.alpha_end), alpha_end, rtol=tol, atol=tol)
    if margin is not None:
      np.testing.assert_allclose(float(res.margin), margin, rtol=tol, atol=tol)
  if expected == "ZERO_VELOCITY":
    assert bool(res.capturable) == (name == "zero_vel_static")
  for f in (res.margin, res.alpha_end, res.dalpha_end, res.stop_time, res.final_com, res.s_min, res.s_max):
    assert np.all(np.isfinite(np.asarray(f)))


def _swing_back_from_rest(contacts, mu, speed):
  """Where the first C3.3 restart stops, by the reference's LPs and an ODE solver: ``(x, ddalpha there)``."""
  from scipy.integrate import solve_ivp
  from capjax.reference.core import _Problem

  class _NoCount:  # the reference counts its LPs; not needed here
    def __getattr__(self, k):
      return 0

    def __setattr__(self, k, v):
      pass

  first = reference_capturability(np.zeros(3), np.array([speed, 0, 0.0]), *contacts, mu)
  origin, direction = np.array([first.alpha_end, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])
  lp = _Problem(origin, direction, *contacts, mu, (0.0, 0.0, -G), None, None, _NoCount())
  dd = lambda a: lp.value(a, 1)[1]
  stop = lambda t, y: y[1] if t > 1e-6 else 1.0
  stop.terminal, stop.direction = True, -1
  sol = solve_ivp(lambda t, y: [y[1], dd(y[0])], [0, 5], [0.0, 0.0], events=stop, max_step=2e-3, rtol=1e-9,
                  atol=1e-12)
  a = sol.y[0, -1]
  return origin[0] - a, dd(a)


def test_c33_settled_by_reversing():
  """Hanging from a ledge with mu = 1: the CoM swings past S = [-0.1, 0.1] and stops at
  a = -0.1 + sqrt(0.01 + d^2/g); reversed, ddalpha' = g (a - alpha' - 0.1) is one linear
  (harmonic) piece, so it stops at alpha = 0.2 - a, inside S, with margin g (a - 0.1)."""
  d = 1.0
  a = -0.1 + math.sqrt(0.01 + d * d / G)
  ref = reference_capturability(np.zeros(3), np.array([d, 0, 0.0]), *LEDGE, 1.0)
  assert ref.status == "C3.3"  # the paper's algorithm stops here
  res = capjax.capturability(jnp.zeros(3), jnp.array([d, 0, 0.0]), capjax.make_contacts(*LEDGE, 1.0))
  assert int(res.status) == Status.C3_3_CAPTURABLE and bool(res.capturable)
  np.testing.assert_allclose(float(res.margin), G * (a - 0.1), rtol=1e-9)
  np.testing.assert_allclose(float(res.alpha_end), 0.2 - a, rtol=1e-9)
  np.testing.assert_allclose(np.asarray(res.final_com), [0.2 - a, 0, 0], atol=1e-9)
  # mu = 0.5: the swing back starts at rest and stops inside S on the first
  # restart. Oracle: the reference's LP for ddalpha_min along the reversed
  # line, integrated by solve_ivp from rest to the next stop.
  res = capjax.capturability(jnp.zeros(3), jnp.array([d, 0, 0.0]), capjax.make_contacts(*LEDGE, 0.5))
  x_stop, acc = _swing_back_from_rest(LEDGE, 0.5, d)
  assert -0.1 <= x_stop <= 0.1
  assert int(res.status) == Status.C3_3_CAPTURABLE and bool(res.capturable)
  np.testing.assert_allclose(float(res.final_com[0]), x_stop, atol=1e-5)
  np.testing.assert_allclose(float(res.margin), -acc, rtol=1e-4)
  off = capjax.capturability(jnp.zeros(3), jnp.array([d, 0, 0.0]), capjax.make_contacts(*LEDGE, 1.0),
                             config=capjax.Config(max_reversals=0))
  assert int(off.status) == Status.C3_3
