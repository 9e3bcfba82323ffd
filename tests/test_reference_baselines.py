"""Tests of the float64 oracle of the capture-point baselines (capjax.reference.baselines).

Hand-checkable geometry (unit square, degenerate hulls, a capture point by
hand, the robustness of symmetric stances in closed form), the flat-ground
identity "support polygon = convex hull", and cross-checks between three
independent LP formulations: the robustness LP, the support-function LPs of
the polygon and the feasibility LP of ``reference_static_equilibrium``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from capjax.reference import (
  reference_capture_point,
  reference_convex_hull_margin,
  reference_polygon_signed_distance,
  reference_robustness,
  reference_static_equilibrium,
  reference_static_region_contains,
  reference_support_polygon,
)

G = 9.81
UP = np.array([0.0, 0.0, 1.0])
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def rect(cx, cy, z=0.0, a=0.1, b=0.05):
  """The 4 corners (4, 3) of a horizontal 2a x 2b foot centred at (cx, cy, z)."""
  return np.array([[cx + sx * a, cy + sy * b, z] for sx in (1, -1) for sy in (1, -1)])


def two_feet(z=0.0):
  points = np.vstack([rect(0.0, 0.1, z), rect(0.0, -0.1, z)])
  return points, np.tile(UP, (8, 1))


def hand_on_wall():
  """Two flat feet and a hand on a wall in front at x = 0.5 (normal -x), 1.2 m up."""
  feet, n = two_feet()
  points = np.vstack([feet, [[0.5, 0.0, 1.2]]])
  normals = np.vstack([n, [[-1.0, 0.0, 0.0]]])
  return points, normals, 0.7


# ---------------------------------------------------------------------------
# Hull margin / polygon distance
# ---------------------------------------------------------------------------
def test_unit_square_margin():
  f = reference_convex_hull_margin
  assert f([0.5, 0.5], SQUARE) == pytest.approx(0.5)
  assert f([0.2, 0.5], SQUARE) == pytest.approx(0.2)
  assert f([2.0, 0.5], SQUARE) == pytest.approx(-1.0)          # facing an edge
  assert f([-0.3, 0.4], SQUARE) == pytest.approx(-0.3)
  assert f([2.0, 2.0], SQUARE) == pytest.approx(-math.sqrt(2.0))  # corner region
  assert f([-3.0, -4.0], SQUARE) == pytest.approx(-5.0)
  assert f([1.0, 0.3], SQUARE) == pytest.approx(0.0, abs=1e-15)  # on an edge
  assert f([1.0, 1.0], SQUARE) == pytest.approx(0.0, abs=1e-15)  # on a vertex
  # Interior points, duplicates and vertex order change nothing.
  pts = np.vstack([SQUARE[::-1], [[0.5, 0.5], [0.2, 0.7]], SQUARE])
  assert f([0.5, 0.5], pts) == pytest.approx(0.5)
  assert f([2.0, 2.0], pts) == pytest.approx(-math.sqrt(2.0))
  assert reference_polygon_signed_distance([0.25, 0.5], SQUARE[[2, 0, 3, 1]]) == pytest.approx(0.25)
  # 3-D points are projected on the ground.
  pts3 = np.hstack([SQUARE, [[0.0], [0.3], [-0.2], [1.0]]])
  assert f([0.5, 0.4], pts3) == pytest.approx(0.4)
  with pytest.raises(ValueError, match="shape"):
    f([0.5, 0.5], np.zeros((3, 4)))


def test_degenerate_hulls():
  f = reference_convex_hull_margin
  # A single point (also repeated): minus the distance to it, 0 on it.
  assert f([3.0, 4.0], [[0.0, 0.0]]) == pytest.approx(-5.0)
  assert f([1.0, 1.0], [[1.0, 2.0]] * 3) == pytest.approx(-1.0)
  assert f([1.0, 2.0], [[1.0, 2.0]] * 3) == 0.0
  # Collinear points: a segment from (0, 0) to (2, 2).
  seg = [[1.0, 1.0], [0.0, 0.0], [2.0, 2.0], [0.5, 0.5]]
  assert f([1.0, 1.0], seg) == 0.0
  assert f([0.0, 2.0], seg) == pytest.approx(-math.sqrt(2.0))  # beside the middle
  assert f([3.0, 2.0], seg) == pytest.approx(-1.0)             # beyond an end
  assert f([-1.0, -1.0], seg) == pytest.approx(-math.sqrt(2.0))
  # Two points.
  assert f([0.5, 1.0], [[0.0, 0.0], [1.0, 0.0]]) == pytest.approx(-1.0)
  # Nothing at all (an empty support polygon).
  assert f([0.0, 0.0], np.zeros((0, 2))) == -math.inf
  assert reference_polygon_signed_distance([0.0, 0.0], np.zeros((0, 2))) == -math.inf


def test_hull_margin_matches_halfplane_distance():
  # Inside a convex polygon the distance to the boundary is the smallest
  # distance to an edge line; outside it is the distance to the nearest point,
  # found here by dense sampling of the boundary.
  rng = np.random.default_rng(0)
  pts = rng.normal(size=(12, 2))
  from scipy.spatial import ConvexHull
  hull = ConvexHull(pts)
  v = pts[hull.vertices]
  edges = [(v[i], v[(i + 1) % len(v)]) for i in range(len(v))]
  s = np.linspace(0.0, 1.0, 20001)[:, None]
  boundary = np.vstack([a + s * (b - a) for a, b in edges])
  for q in rng.normal(scale=1.5, size=(40, 2)):
    d = reference_convex_hull_margin(q, pts)
    lines = -(hull.equations[:, :2] @ q + hull.equations[:, 2])
    if np.all(lines >= 0.0):
      assert d == pytest.approx(lines.min(), abs=1e-12)
    else:
      assert d == pytest.approx(-np.min(np.linalg.norm(boundary - q, axis=1)), abs=1e-4)


# ---------------------------------------------------------------------------
# Capture point
# ---------------------------------------------------------------------------
def test_capture_point_by_hand():
  com, vel = np.array([0.1, 0.2, 0.9]), np.array([0.3, -0.6, 0.5])
  points, _ = two_feet()
  w = math.sqrt(G / 0.9)
  np.testing.assert_allclose(reference_capture_point(com, vel, points),
                             [0.1 + 0.3 / w, 0.2 - 0.6 / w], rtol=0, atol=1e-15)
  # Height over the mean z of the *active* contacts: two points at z = 0.1
  # and one masked out at z = 0.5.
  pts = np.array([[0.0, 0.1, 0.1], [0.0, -0.1, 0.1], [0.3, 0.0, 0.5]])
  w = math.sqrt(G / 0.8)
  np.testing.assert_allclose(reference_capture_point(com, vel, pts, mask=[True, True, False]),
                             [0.1 + 0.3 / w, 0.2 - 0.6 / w], atol=1e-15)
  # Explicit height, other gravity magnitude.
  w = math.sqrt(3.7 / 0.5)
  np.testing.assert_allclose(
    reference_capture_point(com, vel, None, gravity=(0, 0, -3.7), height=0.5),
    [0.1 + 0.3 / w, 0.2 - 0.6 / w], atol=1e-15)
  # Zero velocity: the CoM ground projection.
  np.testing.assert_allclose(reference_capture_point(com, np.zeros(3), points), com[:2])


def test_capture_point_errors():
  com, vel = np.array([0.0, 0.0, 0.9]), np.array([0.3, 0.0, 0.0])
  points, _ = two_feet()
  with pytest.raises(ValueError, match="positive CoM height"):
    reference_capture_point(np.array([0.0, 0.0, -0.1]), vel, points)
  with pytest.raises(ValueError, match="positive CoM height"):
    reference_capture_point(com, vel, points, height=0.0)
  with pytest.raises(ValueError, match="no active contact"):
    reference_capture_point(com, vel, points, mask=np.zeros(8, bool))
  with pytest.raises(ValueError, match="gravity along -z"):
    reference_capture_point(com, vel, points, gravity=(1.0, 0.0, -9.7))


# ---------------------------------------------------------------------------
# Robustness
# ---------------------------------------------------------------------------
def test_robustness_closed_form():
  # Symmetric stance, CoM over its centre: the best beta is uniform, and the
  # vertical components sum to m g, each generator having u_z = 1/sqrt(1+mu^2):
  # b = m g sqrt(1 + mu^2) / (4 K).
  mass, mu = 2.0, 0.6
  b_1 = reference_robustness([0.0, 0.0, 1.0], [[0.0, 0.0, 0.0]], [UP], mu, mass)
  assert b_1 == pytest.approx(mass * G * math.sqrt(1 + mu * mu) / 4, rel=1e-9)
  points, normals = two_feet()
  b_8 = reference_robustness([0.0, 0.0, 0.9], points, normals, mu, mass)
  assert b_8 == pytest.approx(mass * G * math.sqrt(1 + mu * mu) / 32, rel=1e-9)
  # Independent of the CoM height and linear in the mass (vertical gravity).
  q = [0.04, -0.12]
  b = reference_robustness([*q, 0.9], points, normals, mu, 1.0)
  assert reference_robustness([*q, 1.7], points, normals, mu, 1.0) == pytest.approx(b, abs=1e-9)
  assert reference_robustness([*q, 0.9], points, normals, mu, 3.0) == pytest.approx(3 * b, abs=1e-8)


def test_robustness_caps_and_infeasible():
  points, normals = two_feet()
  mass = 1.5
  # No contact: G beta = w has no solution -> -cap.
  assert reference_robustness([0, 0, 1], points, normals, 0.5, mass, mask=np.zeros(8, bool)) \
    == pytest.approx(-mass * G)
  assert reference_robustness([0, 0, 1], points, normals, 0.5, mass, cap=2.0,
                              mask=np.zeros(8, bool)) == -2.0
  # A single point with the CoM not above it: no wrench balances the weight.
  assert reference_robustness([0.1, 0, 1], [[0, 0, 0]], [UP], 0.5, mass) == pytest.approx(-mass * G)
  # Far outside: clipped to -cap; a cap below the optimum clips from above.
  assert reference_robustness([0.8, 0, 1], points, normals, 0.5, mass, cap=0.1) == -0.1
  assert reference_robustness([0.0, 0, 1], points, normals, 0.5, mass, cap=0.1) == pytest.approx(0.1)
  with pytest.raises(ValueError):
    reference_robustness([0, 0, 1], points, normals, 0.5, 0.0)
  with pytest.raises(ValueError, match="gravity along -z"):
    reference_robustness([0, 0, 1], points, normals, 0.5, 1.0, gravity=(0.0, 0.0, 9.81))


def test_robustness_sign_matches_static_equilibrium():
  rng = np.random.default_rng(1)
  points, normals = two_feet()
  mu, checked = 0.5, 0
  for q in rng.uniform([-0.2, -0.3], [0.2, 0.3], size=(300, 2)):
    com = np.array([q[0], q[1], 0.9])
    b = reference_robustness(com, points, normals, mu, 1.0)
    if abs(b) < 1e-6:
      continue
    assert (b > 0) == reference_static_equilibrium(com, points, normals, mu), (q, b)
    # Flat ground: the region is the convex hull (rectangle |x|<=0.1, |y|<=0.15).
    assert (b > 0) == (abs(q[0]) < 0.1 and abs(q[1]) < 0.15)
    checked += 1
  assert checked >= 290
  assert reference_static_region_contains([0.05, 0.1], points, normals, mu)
  assert not reference_static_region_contains([0.15, 0.1], points, normals, mu)


# ---------------------------------------------------------------------------
# Support polygon
# ---------------------------------------------------------------------------
def _same_polygon(P, Q, tol):
  """Both vertex sets lie on each other's boundary and every vertex of Q is matched."""
  for p in P:
    assert abs(reference_polygon_signed_distance(p, Q)) < tol
  for q in Q:
    assert np.min(np.linalg.norm(P - q, axis=1)) < tol


def _is_ccw_convex(P):
  e = np.roll(P, -1, axis=0) - P
  cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
  return bool(np.all(cross > 0.0))


def test_support_polygon_flat_feet_is_convex_hull():
  # Four coplanar horizontal feet (a quadruped stance, raised to z = 0.2).
  points = np.vstack([rect(0.3, 0.15, 0.2), rect(0.35, -0.2, 0.2),
                      rect(-0.3, 0.2, 0.2, 0.08, 0.06), rect(-0.25, -0.15, 0.2)])
  normals = np.tile(UP, (16, 1))
  P = reference_support_polygon(points, normals, 1.0)
  from scipy.spatial import ConvexHull
  H = points[ConvexHull(points[:, :2]).vertices, :2]
  assert P.shape == H.shape
  assert _is_ccw_convex(P)
  _same_polygon(P, H, 1e-6)


def test_support_polygon_degenerate_and_empty():
  # One point contact: the CoM must be right above it.
  P = reference_support_polygon([[0.3, -0.2, 0.1]], [UP], 0.5, n_directions=36)
  np.testing.assert_allclose(P, [[0.3, -0.2]], atol=1e-8)
  # Two flat point contacts: the segment between them.
  P = reference_support_polygon([[0.0, 0.1, 0.0], [0.0, -0.1, 0.0]], [UP, UP], 0.5, n_directions=36)
  assert P.shape == (2, 2)
  np.testing.assert_allclose(P[np.argsort(P[:, 1])], [[0.0, -0.1], [0.0, 0.1]], atol=1e-8)
  # A flat foot on a 30 degree slope with mu = 0.5 < tan 30: no equilibrium.
  th = math.radians(30.0)
  n = np.tile([math.sin(th), 0.0, math.cos(th)], (4, 1))
  P = reference_support_polygon(rect(0.0, 0.0), n, 0.5, n_directions=36)
  assert P.shape == (0, 2)
  assert reference_robustness([0.0, 0.0, 1.0], rect(0.0, 0.0), n, 0.5, 1.0) < 0.0
  # No active contact.
  assert reference_support_polygon(*two_feet(), 0.5, mask=np.zeros(8, bool)).shape == (0, 2)


def test_support_polygon_non_coplanar_differs_from_hull():
  points, normals, mu = hand_on_wall()
  P = reference_support_polygon(points, normals, mu)
  assert _is_ccw_convex(P)
  hull_xy = points[:, :2]
  # Pushing on the wall lets the CoM lean beyond the hand: inside the polygon,
  # outside the hull, and statically balanced.
  q_in = np.array([0.65, 0.0])
  assert reference_convex_hull_margin(q_in, hull_xy) < -0.1
  assert reference_polygon_signed_distance(q_in, P) > 0.05
  assert reference_robustness([*q_in, 0.9], points, normals, mu, 1.0) > 1e-3
  q_out = np.array([0.85, 0.0])
  assert reference_polygon_signed_distance(q_out, P) < -0.05
  assert reference_robustness([*q_out, 0.9], points, normals, mu, 1.0) < -1e-3
  # The vertices are on the boundary of the static region: zero robustness.
  for v in P[::3]:
    assert abs(reference_robustness([*v, 1.0], points, normals, mu, 1.0)) < 1e-6
  # Robustness sign = polygon membership away from the boundary (the polygon
  # is an inner approximation to within a few mm for 720 directions).
  rng = np.random.default_rng(2)
  n_checked = 0
  for q in rng.uniform([-0.2, -0.35], [0.9, 0.35], size=(150, 2)):
    d = reference_polygon_signed_distance(q, P)
    if abs(d) < 5e-3:
      continue
    b = reference_robustness([*q, 1.1], points, normals, mu, 1.0)
    assert (b > 0) == (d > 0), (q, d, b)
    n_checked += 1
  assert n_checked >= 130


def test_support_polygon_tilted_feet():
  # Two feet on slopes at different heights: the polygon is not the hull.
  th = math.radians(20.0)
  points = np.vstack([rect(0.0, 0.15, 0.0), rect(0.3, -0.15, 0.25)])
  normals = np.vstack([np.tile([0.0, -math.sin(th), math.cos(th)], (4, 1)),
                       np.tile([-math.sin(th), 0.0, math.cos(th)], (4, 1))])
  P = reference_support_polygon(points, normals, 0.5, n_directions=360)
  assert _is_ccw_convex(P)
  from scipy.spatial import ConvexHull
  H = points[ConvexHull(points[:, :2]).vertices, :2]
  hausdorff = max(max(abs(reference_polygon_signed_distance(h, P)) for h in H),
                  max(abs(reference_polygon_signed_distance(p, H)) for p in P))
  assert hausdorff > 5e-3
  # A hull corner that is outside the polygon is statically unbalanced.
  corner = H[np.argmin([reference_polygon_signed_distance(h, P) for h in H])]
  assert reference_polygon_signed_distance(corner, P) < -5e-3
  assert reference_robustness([*corner, 0.9], points, normals, 0.5, 1.0) < 0.0
  assert not reference_static_region_contains(corner, points, normals, 0.5)
  centre = P.mean(axis=0)
  assert reference_robustness([*centre, 0.9], points, normals, 0.5, 1.0) > 0.0
  assert reference_static_region_contains(centre, points, normals, 0.5)


def test_support_polygon_rejects_tilted_gravity():
  with pytest.raises(ValueError, match="gravity along -z"):
    reference_support_polygon(*two_feet(), 0.5, gravity=(0.5, 0.0, -9.8))
