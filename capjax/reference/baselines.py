"""Independent float64 reference ("oracle") for the capture-point baselines.

Del Prete, Tonneau & Mansard, T-RO 2018, Sections IV-V compare the
capturability margin with two capture-point margins:

* the signed distance of the instantaneous capture point (eq. 14) to the
  convex hull of the contact points projected on the ground;
* its signed distance to the static-equilibrium support polygon (Bretl &
  Lall 2008), which differs from the hull for non-coplanar contacts.

This module computes those ingredients one state at a time, plus the
static-equilibrium robustness LP of Del Prete et al. 2016 ("Fast algorithms to
test robust static equilibrium for legged robots", the paper's ref. [6]),
whose sign tells whether a CoM position is statically balanced.  It is plain
numpy + scipy (Qhull, HiGHS) and imports nothing from the JAX engine; friction
cones are the 4-generator pyramids of :func:`capjax.reference.core.reference_generators`.

Units and conventions
---------------------
* Positions in m, velocities in m/s, gravity in m/s^2, masses in kg;
  robustness in N (generator coefficients; generators are unit vectors).
* Gravity must be vertical and pointing down, ``(0, 0, -|g|)`` up to a
  relative 1e-12: "ground plane", "xy" and "support polygon" are only
  meaningful then (the static region is a vertical prism only when gravity is
  parallel to z).  Anything else raises ValueError.
* Signed distances are positive inside, negative outside, 0 on the boundary.
  Degenerate hulls/polygons (one point, a segment) have no interior: their
  signed distance is minus the distance to the point/segment.  An empty set
  (no contact, empty support polygon) has signed distance -inf.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, QhullError

from .core import reference_generators, reference_static_equilibrium

__all__ = [
  "reference_capture_point",
  "reference_convex_hull_margin",
  "reference_polygon_signed_distance",
  "reference_robustness",
  "reference_static_region_contains",
  "reference_support_polygon",
]

# Tighter than HiGHS' 1e-7 defaults: the LPs are tiny and scaled to unit
# weight, so support points and robustness values come out accurate to ~1e-10.
_HIGHS_OPTIONS = {
  "primal_feasibility_tolerance": 1e-10,
  "dual_feasibility_tolerance": 1e-10,
}

_GRAVITY_TOL_REL = 1e-12   # allowed horizontal gravity, relative to |g|
_DEDUP_TOL = 1e-9          # m: support points closer than this are one vertex
_COLLINEAR_TOL = 1e-9      # m: a vertex this close to its neighbours' chord is dropped


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------
def _vertical_gravity(gravity) -> float:
  """|g| (m/s^2) after checking that gravity is ``(0, 0, -|g|)``."""
  g = np.asarray(gravity, dtype=np.float64).reshape(3)
  norm = float(np.linalg.norm(g))
  if not norm > 0.0 or not np.all(np.isfinite(g)):
    raise ValueError(f"gravity must be finite and non-zero, got {g}")
  if np.hypot(g[0], g[1]) > _GRAVITY_TOL_REL * norm or g[2] >= 0.0:
    raise ValueError(
      f"the capture-point baselines require gravity along -z, got {g}: the ground "
      "plane and the support polygon are only defined for vertical gravity")
  return norm


def _contacts(points, normals, mu, tangents, mask):
  """Active contacts as (points (K, 3), generators (K, 4, 3))."""
  points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
  normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
  if points.shape != normals.shape:
    raise ValueError("points and normals must both have shape (K, 3)")
  K = points.shape[0]
  mu = np.broadcast_to(np.asarray(mu, dtype=np.float64), (K,))
  if tangents is not None:
    tangents = np.asarray(tangents, dtype=np.float64).reshape(K, 3)
  if mask is not None:
    keep = np.asarray(mask, dtype=bool).reshape(K)
    points, normals, mu = points[keep], normals[keep], mu[keep]
    if tangents is not None:
      tangents = tangents[keep]
  if points.shape[0] == 0:
    return points, np.zeros((0, 4, 3))
  return points, reference_generators(normals, mu, tangents)


def _linprog(c, A_ub, b_ub, A_eq, b_eq, bounds):
  """HiGHS with tight tolerances; on a numerical failure (status 4) retried
  without presolve, then with default tolerances.  Returns the OptimizeResult
  (status 0 optimal, 2 infeasible, 3 unbounded)."""
  res = None
  for opts in (dict(_HIGHS_OPTIONS), dict(_HIGHS_OPTIONS, presolve=False), {"presolve": False}):
    res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds,
                  method="highs", options=opts)
    if res.status in (0, 2, 3):
      return res
  raise RuntimeError(f"HiGHS failed: status {res.status}: {res.message}")


def _point_segment_distance(q, a, b) -> float:
  """Euclidean distance from q to the segment [a, b] (all (2,)); a == b allowed."""
  d = b - a
  dd = float(d @ d)
  t = 0.0 if dd == 0.0 else min(1.0, max(0.0, float((q - a) @ d) / dd))
  return float(np.linalg.norm(q - (a + t * d)))


def _degenerate_segment(pts):
  """End points of the segment spanned by (almost) collinear points (N, 2):
  the extremes along the principal direction (a == b for a single point)."""
  centre = pts.mean(axis=0)
  _, _, vt = np.linalg.svd(pts - centre)
  t = (pts - centre) @ vt[0]
  return pts[int(np.argmin(t))], pts[int(np.argmax(t))]


def _hull_signed_distance(q_xy, pts) -> float:
  """Signed distance from q (2,) to the boundary of conv(pts (N, 2))."""
  q = np.asarray(q_xy, dtype=np.float64).reshape(2)
  pts = np.asarray(pts, dtype=np.float64)
  if pts.size == 0:
    return -math.inf
  if pts.ndim != 2 or pts.shape[1] not in (2, 3):
    raise ValueError(f"points must have shape (K, 2) (or (K, 3), projected), got {pts.shape}")
  pts = pts[:, :2]
  if not np.all(np.isfinite(pts)) or not np.all(np.isfinite(q)):
    raise ValueError("points must be finite")
  try:
    hull = ConvexHull(pts)
  except (QhullError, ValueError):
    # Fewer than 3 distinct points or all collinear: a point or a segment,
    # which has no interior.
    a, b = _degenerate_segment(pts)
    d = _point_segment_distance(q, a, b)
    return -d if d > 0.0 else 0.0
  v = pts[hull.vertices]                   # counter-clockwise in 2-D
  d = min(_point_segment_distance(q, v[i], v[(i + 1) % len(v)]) for i in range(len(v)))
  # hull.equations: unit outward normals and offsets, n.x + off <= 0 inside.
  inside = float(np.max(hull.equations[:, :2] @ q + hull.equations[:, 2])) <= 0.0
  return d if inside else -d


# ---------------------------------------------------------------------------
# Capture point and hull margin
# ---------------------------------------------------------------------------
def reference_capture_point(com, com_vel, points, mask=None, gravity=(0.0, 0.0, -9.81),
                            height=None) -> np.ndarray:
  """Instantaneous capture point ``c_xy + dc_xy / omega`` (paper eq. 14).

  Parameters
  ----------
  com, com_vel : (3,) arrays
    CoM position (m) and velocity (m/s).
  points : (K, 3) array or None
    Contact points (m); only used for the height (may be None when ``height``
    is given).
  mask : (K,) bool array or None
    Active contacts (default: all).
  gravity : (3,) array
    Gravity (m/s^2), must be ``(0, 0, -|g|)``.
  height : float or None
    Pendulum height h (m).  Default: CoM z minus the mean z of the active
    contact points.

  Returns
  -------
  (2,) array
    Capture point (m), ``omega = sqrt(|g| / h)`` (1/s).

  Raises ValueError when h <= 0 or (without ``height``) no contact is active.
  """
  g = _vertical_gravity(gravity)
  com = np.asarray(com, dtype=np.float64).reshape(3)
  com_vel = np.asarray(com_vel, dtype=np.float64).reshape(3)
  if height is None:
    if points is None:
      raise ValueError("either points or height is needed")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if mask is not None:
      pts = pts[np.asarray(mask, dtype=bool).reshape(pts.shape[0])]
    if pts.shape[0] == 0:
      raise ValueError("no active contact: the capture-point height is undefined")
    h = float(com[2] - pts[:, 2].mean())
  else:
    h = float(height)
  if not h > 0.0:
    raise ValueError(f"the capture point needs a positive CoM height, got h = {h}")
  omega = math.sqrt(g / h)
  return com[:2] + com_vel[:2] / omega


def reference_convex_hull_margin(q_xy, points_xy) -> float:
  """Signed distance (m) from ``q_xy (2,)`` to the boundary of the convex hull
  of ``points_xy (K, 2)``: positive inside, negative outside, 0 on it.
  ``(K, 3)`` points are projected on the ground (their z is dropped).

  The hull comes from Qhull; the distance is the minimum over the hull edges
  of explicit point-to-segment distances.  A degenerate hull (one point,
  duplicates only, collinear points) is a point or a segment: the result is
  minus the distance to it (0 on it).  No points: -inf.
  """
  return _hull_signed_distance(q_xy, points_xy)


def reference_polygon_signed_distance(q_xy, vertices) -> float:
  """Signed distance (m) from ``q_xy (2,)`` to the boundary of the convex
  polygon with ``vertices (V, 2)`` (any order; their convex hull is used),
  positive inside.  Same degenerate rules as
  :func:`reference_convex_hull_margin`; an empty polygon (V = 0, e.g. an empty
  support polygon) gives -inf."""
  return _hull_signed_distance(q_xy, vertices)


# ---------------------------------------------------------------------------
# Static equilibrium: robustness LP and support polygon
# ---------------------------------------------------------------------------
def _wrench_matrix(points, gens, origin):
  """(6, 4K) map from generator coefficients to the contact wrench about
  ``origin`` (force rows, then moment rows)."""
  u = gens.reshape(-1, 3)
  r = np.repeat(points - origin, 4, axis=0)
  return np.vstack([u.T, np.cross(r, u).T])


def reference_robustness(com, points, normals, mu, mass, gravity=(0.0, 0.0, -9.81), cap=None,
                         tangents=None, mask=None) -> float:
  """Static-equilibrium robustness of a CoM position (Del Prete et al. 2016).

  ``maximize b  s.t.  G beta = w,  beta_j >= b for every generator j,  b <= cap``
  with ``G (6, 4K)`` the generator-to-wrench map about the CoM and
  ``w = (-m g, 0)`` (the contacts carry the weight, zero moment about the CoM).
  beta is free, so b < 0 measures how far from feasible the CoM is.

  Parameters
  ----------
  com : (3,) array
    CoM position (m).  With vertical gravity only its xy matters.
  points, normals : (K, 3) arrays
    Contact points (m) and normals.
  mu : float or (K,) array
    Friction coefficients (4-generator pyramids).
  mass : float
    Mass (kg), > 0.
  gravity : (3,) array
    ``(0, 0, -|g|)`` (m/s^2).
  cap : float or None
    Upper bound on b (N), > 0; default ``mass * |g|``.
  tangents, mask : optional
    As in :func:`capjax.reference.core.reference_static_equilibrium`.

  Returns
  -------
  float
    b in N (a generator coefficient), clipped to ``[-cap, cap]``; ``-cap`` when
    ``G beta = w`` has no solution at all (e.g. no active contact).  b >= 0 iff
    the CoM is in static equilibrium; generically b > 0 iff its xy lies in the
    interior of the support polygon and b = 0 on its boundary.
  """
  if not mass > 0.0:
    raise ValueError("mass must be positive")
  g = _vertical_gravity(gravity)
  weight = mass * g
  cap = weight if cap is None else float(cap)
  if not cap > 0.0:
    raise ValueError("cap must be positive")
  com = np.asarray(com, dtype=np.float64).reshape(3)
  pts, gens = _contacts(points, normals, mu, tangents, mask)
  if pts.shape[0] == 0:
    return -cap
  # The LP is positively homogeneous in w: solve it per unit weight
  # (w = (0, 0, 1, 0, 0, 0)) for good scaling and rescale b by m |g|.
  G = _wrench_matrix(pts, gens, com)
  n = G.shape[1]
  w = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
  c = np.zeros(n + 1)
  c[-1] = -1.0                                             # maximize b
  A_ub = np.hstack([-np.eye(n), np.ones((n, 1))])          # b - beta_j <= 0
  A_eq = np.hstack([G, np.zeros((6, 1))])
  bounds = [(None, None)] * n + [(None, cap / weight)]
  res = _linprog(c, A_ub, np.zeros(n), A_eq, w, bounds)
  if res.status == 2:
    return -cap
  if res.status != 0:  # b is bounded above by cap, so "unbounded" cannot be genuine
    raise RuntimeError(f"robustness LP: unexpected status {res.status}: {res.message}")
  return float(np.clip(res.x[-1] * weight, -cap, cap))


def reference_static_region_contains(q_xy, points, normals, mu, gravity=(0.0, 0.0, -9.81),
                                     tangents=None, mask=None) -> bool:
  """True iff a CoM with ground position ``q_xy (2,)`` (m) is in static
  equilibrium (one feasibility LP, via
  :func:`capjax.reference.core.reference_static_equilibrium`; the CoM height
  does not matter for vertical gravity, so the mean contact height is used)."""
  _vertical_gravity(gravity)
  q = np.asarray(q_xy, dtype=np.float64).reshape(2)
  pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
  z = float(pts[:, 2].mean()) if pts.shape[0] else 0.0
  return reference_static_equilibrium(np.array([q[0], q[1], z]), points, normals, mu,
                                      gravity=gravity, tangents=tangents, mask=mask)


def _drop_collinear(v):
  """Removes vertices of a CCW polygon (V, 2) lying within _COLLINEAR_TOL of
  the chord of their neighbours (LP round-off leaves such near-flat bumps)."""
  v = list(v)
  changed = True
  while changed and len(v) > 3:
    changed = False
    for i in range(len(v)):
      a, b, c = v[i - 1], v[i], v[(i + 1) % len(v)]
      if _point_segment_distance(b, a, c) < _COLLINEAR_TOL:
        del v[i]
        changed = True
        break
  return np.array(v)


def reference_support_polygon(points, normals, mu, gravity=(0.0, 0.0, -9.81), n_directions=720,
                              radius=10.0, tangents=None, mask=None) -> np.ndarray:
  """Static-equilibrium support polygon (Bretl & Lall 2008) by support LPs.

  The set of CoM ground positions (x, y) admitting static equilibrium with the
  given contacts (independent of the CoM height and the mass for vertical
  gravity).  For each of ``n_directions`` uniformly spaced unit directions u,
  one LP in (beta >= 0, x, y) maximizes ``u . (x, y)`` subject to static
  equilibrium, with ``|x - px|, |y - py| <= radius`` around the centroid p of
  the contact points (the region may be unbounded with non-coplanar
  contacts).

  Parameters
  ----------
  points, normals : (K, 3) arrays
    Contact points (m) and normals.
  mu : float or (K,) array
    Friction coefficients (4-generator pyramids).
  gravity : (3,) array
    ``(0, 0, -|g|)`` (m/s^2).
  n_directions : int
    Number of support directions.  The vertices found are exact (to the LP
    tolerance, ~1e-10 m); a vertex whose normal cone is narrower than
    ``2 pi / n_directions`` may be cut off (an inner approximation).
  radius : float
    Half-size (m) of the box bounding (x, y).
  tangents, mask : optional
    As in :func:`capjax.reference.core.reference_static_equilibrium`.

  Returns
  -------
  (V, 2) array
    Vertices (m), counter-clockwise, duplicates (within 1e-9 m) and
    collinear points removed.  V = 1 or 2 for a degenerate (point / segment)
    region, V = 0 (shape (0, 2)) for an empty one.
  """
  _vertical_gravity(gravity)
  if not radius > 0.0 or int(n_directions) < 3:
    raise ValueError("radius must be > 0 and n_directions >= 3")
  pts, gens = _contacts(points, normals, mu, tangents, mask)
  if pts.shape[0] == 0:
    return np.zeros((0, 2))
  centre = pts.mean(axis=0)
  # Per unit weight and relative to the centroid: sum f = e_z and
  # sum r_i x f_i = c' x e_z = (y', -x', 0), with (x', y') = (x, y) - p_xy.
  G = _wrench_matrix(pts, gens, centre)
  n = G.shape[1]
  A_eq = np.hstack([G, np.zeros((6, 2))])
  A_eq[3, n + 1] = -1.0
  A_eq[4, n] = 1.0
  b_eq = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
  bounds = [(0.0, None)] * n + [(-radius, radius)] * 2

  feas = _linprog(np.zeros(n + 2), None, None, A_eq, b_eq, bounds)
  if feas.status == 2:
    return np.zeros((0, 2))
  support = []
  for theta in 2.0 * np.pi * np.arange(int(n_directions)) / int(n_directions):
    c = np.zeros(n + 2)
    c[n:] = -np.cos(theta), -np.sin(theta)
    res = _linprog(c, None, None, A_eq, b_eq, bounds)
    if res.status == 0:   # (an infeasible answer here is LP noise on a sliver region)
      support.append(res.x[n:])
  if not support:
    return np.zeros((0, 2))
  support = np.array(support)

  # Deduplicate (the same vertex supports a whole cone of directions).
  uniq = []
  for s in support:
    if not any(np.linalg.norm(s - t) <= _DEDUP_TOL for t in uniq):
      uniq.append(s)
  uniq = np.array(uniq)
  try:
    hull = ConvexHull(uniq)
  except (QhullError, ValueError):
    a, b = _degenerate_segment(uniq)
    verts = a[None] if np.linalg.norm(b - a) <= _DEDUP_TOL else np.stack([a, b])
    return verts + centre[:2]
  return _drop_collinear(uniq[hull.vertices]) + centre[:2]
