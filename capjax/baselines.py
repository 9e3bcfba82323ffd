"""The capture-point baselines of the paper (Sections IV-V), batched.

The paper judges its margin against the instantaneous capture point (eq. 14)
and its signed distance to two regions of the ground plane:

* the convex hull of the active contact points, projected on the ground;
* the multi-contact support polygon (Bretl & Lall 2008): the CoM ground
  positions that admit static equilibrium.

The support polygon and the robustness measure of the paper's reference [6]
are LPs over the same generator wrenches as the engine
(:func:`capjax.cones.wrench_matrix`) and are solved by the same tableau
(:func:`capjax.simplex.solve`). Everything here is batched over leading
dimensions, jit- and vmap-safe, and finite on every input: a degenerate region
gives a documented value instead of NaN.
"""

from __future__ import annotations

import functools
import math
from typing import Optional

import jax
import jax.numpy as jnp

from capjax import cones, simplex
from capjax._chunks import map_chunks
from capjax.types import Config, Contacts, Polygon, PolygonStatus

#: Regions :func:`capture_point_margin` measures against.
REGIONS = ("convex_hull", "support_polygon")


def _eps(dtype) -> float:
  return 64 * float(jnp.finfo(dtype).eps)


def _flat_contacts(contacts: Contacts, batch, dt) -> Contacts:
  """Broadcasts ``contacts`` to ``batch`` and flattens it to ``(prod(batch), K, ...)``."""
  k = contacts.points.shape[-2]
  n = math.prod(batch)
  bc = lambda x, tail: jnp.broadcast_to(jnp.asarray(x), batch + tail).reshape((n,) + tail)
  return Contacts(points=bc(contacts.points, (k, 3)).astype(dt), normals=bc(contacts.normals, (k, 3)).astype(dt),
                  mu=bc(contacts.mu, (k,)).astype(dt), mask=bc(contacts.mask, (k,)).astype(bool),
                  tangents=None if contacts.tangents is None else bc(contacts.tangents, (k, 3)).astype(dt))


def _dtype(*xs):
  dt = jnp.result_type(*[jnp.asarray(x) for x in xs])
  return dt if jnp.issubdtype(dt, jnp.floating) else jnp.dtype(jnp.result_type(float))


def _check_contacts(contacts: Contacts) -> None:
  if not isinstance(contacts, Contacts):
    raise TypeError(f"contacts must be capjax.Contacts, got {type(contacts).__name__}")
  k = contacts.points.shape[-2] if jnp.ndim(contacts.points) >= 2 else None
  if k is None or contacts.points.shape[-1] != 3 or contacts.normals.shape[-2:] != (k, 3):
    raise ValueError(f"contacts.points and normals must be (..., K, 3), got {jnp.shape(contacts.points)} and "
                     f"{jnp.shape(contacts.normals)}")


# ----------------------------------------------------------------------------
# Capture point
# ----------------------------------------------------------------------------


def capture_height(com, contacts: Contacts):
  """The CoM height ``h`` of the capture point in multi-contact, ``(...)`` [m].

  The linear inverted pendulum needs a height over "the ground"; with contacts
  at several heights we take the height of the CoM above the mean height of the
  active contact points (0 where none is active).
  """
  z = contacts.points[..., 2]
  m = contacts.mask.astype(z.dtype)
  mean_z = jnp.sum(z * m, -1) / jnp.maximum(jnp.sum(m, -1), 1.0)
  return jnp.asarray(com)[..., 2] - mean_z


def capture_point(com, com_vel, contacts: Optional[Contacts] = None, gravity=(0.0, 0.0, -9.81), *, height=None,
                  min_height: float = 1e-2):
  """The instantaneous capture point ``c_xy + dc_xy / omega``, ``omega = sqrt(|g| / h)`` (eq. 14).

  Args:
    com, com_vel: ``(..., 3)`` CoM position [m] and velocity [m/s].
    contacts: gives the default height (:func:`capture_height`); not needed
      when ``height`` is given.
    gravity: ``(3,)`` [m/s^2].
    height: ``(...)`` CoM height ``h`` [m], overriding the default.
    min_height: ``h`` is floored here [m], so a CoM at or below the contacts
      (where the pendulum model means nothing) still gives a finite point.

  Returns:
    ``(..., 2)`` world ``(x, y)`` of the capture point [m].
  """
  com = jnp.asarray(com)
  dt = _dtype(com, com_vel)
  com, com_vel = com.astype(dt), jnp.asarray(com_vel, dt)
  if height is None:
    if contacts is None:
      raise TypeError("capture_point needs contacts or an explicit height")
    height = capture_height(com, contacts)
  h = jnp.maximum(jnp.asarray(height, dt), min_height)
  omega = jnp.sqrt(jnp.linalg.norm(jnp.asarray(gravity, dt), axis=-1) / h)
  return com[..., :2] + com_vel[..., :2] / omega[..., None]


# ----------------------------------------------------------------------------
# Polygons
# ----------------------------------------------------------------------------


def _hull_one(p, m):
  """Gift wrapping of the active points ``p (K, 2)``; vertex indices, CCW."""
  k = p.shape[0]
  scale = jnp.maximum(jnp.max(jnp.where(m[:, None], jnp.abs(p), 0.0)), 1.0)
  eps = _eps(p.dtype)
  ymin = jnp.min(jnp.where(m, p[:, 1], jnp.inf))
  low = m & (p[:, 1] <= ymin + eps * scale)
  start = jnp.argmin(jnp.where(low, p[:, 0], jnp.inf)).astype(jnp.int32)

  def step(c, _):
    cur, d, done, idx, n = c
    rel = p - p[cur]
    dist2 = jnp.sum(rel * rel, -1)
    cand = m & (dist2 > (eps * scale) ** 2)
    # The next hull vertex turns least counter-clockwise from the last edge;
    # among (nearly) collinear ones the farthest, so collinear points drop out.
    ang = jnp.arctan2(d[0] * rel[:, 1] - d[1] * rel[:, 0], d @ rel.T)
    ang = jnp.where(ang < -eps, ang + 2 * jnp.pi, jnp.maximum(ang, 0.0))
    ang = jnp.where(cand, ang, jnp.inf)
    ties = cand & (ang <= jnp.min(ang) + eps)
    nxt = jnp.argmax(jnp.where(ties, dist2, -1.0)).astype(jnp.int32)
    live = ~done
    idx = jnp.where(live & (jnp.arange(k) == n), cur, idx)
    closes = ~jnp.any(cand) | (nxt == start)
    new_d = rel[nxt] / jnp.sqrt(jnp.where(dist2[nxt] > 0, dist2[nxt], 1.0))
    return (jnp.where(live, nxt, cur), jnp.where(live, new_d, d), done | closes, idx,
            n + live.astype(jnp.int32)), None

  d0 = jnp.array([1.0, 0.0], p.dtype)
  init = (start, d0, ~jnp.any(m), jnp.zeros(k, jnp.int32) + start, jnp.zeros((), jnp.int32))
  (_, _, _, idx, n), _ = jax.lax.scan(step, init, None, length=k)
  return idx, n


def _pack(vertices, count, gap, status) -> Polygon:
  """A :class:`Polygon` whose unused slots repeat the last vertex (edges of length 0)."""
  v = vertices.shape[-2]
  slots = jnp.arange(v)
  last = jnp.maximum(count - 1, 0)
  src = jnp.minimum(slots, last[..., None])
  vertices = jnp.take_along_axis(vertices, src[..., None], axis=-2)
  return Polygon(vertices=vertices, mask=slots < count[..., None], count=count.astype(jnp.int32), gap=gap,
                 status=status.astype(jnp.int32))


def convex_hull(contacts: Contacts) -> Polygon:
  """The convex hull of the active contact points projected on the ground.

  Args:
    contacts: leading dims ``...``, capacity ``K``.

  Returns:
    A :class:`Polygon` with capacity ``V = K`` and ``gap = 0``: counter-clockwise
    from the lowest point, collinear points left out. One active point gives a
    point, collinear ones a segment, none ``count = 0`` and
    ``PolygonStatus.EMPTY``.
  """
  _check_contacts(contacts)
  p = contacts.points[..., :2]
  lead = p.shape[:-2]
  pf = p.reshape((-1,) + p.shape[-2:])
  mf = jnp.broadcast_to(contacts.mask, p.shape[:-1]).reshape(pf.shape[:-1])
  idx, n = jax.vmap(_hull_one)(pf, mf)
  verts = jnp.take_along_axis(pf, idx[..., None], axis=-2)
  status = jnp.where(n == 0, PolygonStatus.EMPTY, PolygonStatus.OK)
  poly = _pack(verts, n, jnp.zeros(n.shape, p.dtype), status)
  return jax.tree_util.tree_map(lambda x: x.reshape(lead + x.shape[1:]), poly)


def _signed_distance_one(q, verts, count, empty_value):
  v = verts.shape[0]
  i = jnp.arange(v)
  nxt = jnp.where(i + 1 < count, i + 1, 0)
  a, b = verts, verts[nxt]
  e = b - a
  r = q - a
  len2 = jnp.sum(e * e, -1)
  s = jnp.clip(jnp.sum(r * e, -1) / jnp.where(len2 > 0, len2, 1.0), 0.0, 1.0)
  d = r - s[:, None] * e
  edge = i < jnp.maximum(count, 1)
  d2 = jnp.where(edge, jnp.sum(d * d, -1), jnp.inf)
  dist = jnp.sqrt(jnp.maximum(jnp.min(d2), 0.0) + 0.0)
  # Convex and counter-clockwise: inside iff left of (or on) every edge line.
  # Edges shorter than rounding carry no direction and are skipped.
  scale = 1.0 + jnp.max(jnp.abs(verts))
  tiny = 1e3 * _eps(verts.dtype) * scale
  le = jnp.sqrt(len2)
  side = (e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0]) / jnp.where(le > 0, le, 1.0)
  inside = (count >= 3) & jnp.all(jnp.where(edge & (le > tiny), side >= -tiny, True))
  return jnp.where(count == 0, -empty_value, jnp.where(inside, dist, -dist))


def polygon_signed_distance(q, polygon: Polygon, empty_value: float = 1e3):
  """Signed Euclidean distance from ``q`` to the polygon's boundary, positive inside.

  Args:
    q: ``(..., 2)`` ground points [m].
    polygon: a :class:`Polygon` broadcastable to ``...``.
    empty_value: an empty polygon gives ``-empty_value`` [m]. A point or a
      segment has no inside: minus the distance to it.

  Returns:
    ``(...)`` [m].
  """
  q = jnp.asarray(q)
  batch = jnp.broadcast_shapes(q.shape[:-1], polygon.count.shape)
  v = polygon.vertices.shape[-2]
  n = math.prod(batch)
  dt = _dtype(q, polygon.vertices)
  qf = jnp.broadcast_to(q, batch + (2,)).reshape(n, 2).astype(dt)
  vf = jnp.broadcast_to(polygon.vertices, batch + (v, 2)).reshape(n, v, 2).astype(dt)
  cf = jnp.broadcast_to(polygon.count, batch).reshape(n)
  out = jax.vmap(_signed_distance_one, in_axes=(0, 0, 0, None))(qf, vf, cf, empty_value)
  return out.reshape(batch)


# ----------------------------------------------------------------------------
# LPs on the generator wrenches
# ----------------------------------------------------------------------------


def _robustness_one(W, g_hat, tol, config: Config):
  """``max b`` s.t. ``W beta = [-g_hat; 0]``, ``beta >= b`` on the active generators.

  With ``beta = beta' + b 1`` this is the tableau's form ``W beta' + (W 1) b =
  [-g_hat; 0]`` with ``t = b`` free, maximized (masked generators have zero
  columns, so they take no part).
  """
  n = W.shape[-1]
  layout = simplex.Layout(n)
  z3 = jnp.zeros(3, W.dtype)
  b0 = jnp.concatenate([-g_hat, z3])
  lp = simplex.init(W, W @ jnp.ones(n, W.dtype), b0, jnp.zeros(6, W.dtype), 0.0, -1.0, tol)
  sol = simplex.solve(lp, layout, tol, config.max_iterations, config.bland_after)
  t, _ = simplex.t_value(sol.lp, layout)
  return t, sol.status, sol.lp.has_t


def static_equilibrium_robustness(com, contacts: Contacts, mass=1.0, gravity=(0.0, 0.0, -9.81), *,
                                  config: Config = Config(), with_status: bool = False):
  """The robustness of static equilibrium of the paper's reference [6].

  ``max b`` subject to ``G beta = w``, ``beta_j >= b`` for every active
  generator ``j``: the largest force every generator can keep while the
  contacts hold the robot still (``G``: the unit generators' wrenches about the
  CoM, ``w = (-m g, 0)``). Positive iff the CoM is strictly inside the static
  equilibrium region, 0 on its boundary, negative outside.

  Args:
    com: ``(..., 3)`` [m]; contacts: leading dims broadcastable to ``...``.
    mass: ``(...)`` [kg]; the value scales with it.
    gravity: ``(3,)`` [m/s^2].
    config: LP tolerance and pivot cap.
    with_status: also return the LP's status (:mod:`capjax.simplex`:
      ``OPTIMAL``, ``INFEASIBLE``, ``UNBOUNDED``, ``MAX_STEPS``).

  Returns:
    ``(...)`` [N], clipped to ``+-m |g|`` (the body weight): ``+m |g|`` where
    internal forces make it unbounded, ``-m |g|`` where no contact force
    balances gravity at all. ``0`` where the pivot cap was hit (unknown);
    ``with_status`` tells those apart.
  """
  _check_contacts(contacts)
  com = jnp.asarray(com)
  dt = _dtype(com, contacts.points)
  batch = jnp.broadcast_shapes(com.shape[:-1], contacts.points.shape[:-2], jnp.shape(mass))
  n = math.prod(batch)
  cf = jnp.broadcast_to(com, batch + (3,)).reshape(n, 3).astype(dt)
  kf = _flat_contacts(contacts, batch, dt)
  mf = jnp.broadcast_to(jnp.asarray(mass, dt), batch).reshape(n)
  value, status = _robustness_flat(cf, kf, mf, jnp.asarray(gravity, dt), config)
  value, status = value.reshape(batch), status.reshape(batch)
  return (value, status) if with_status else value


@functools.partial(jax.jit, static_argnames=("config",))
def _robustness_flat(com, contacts, mass, gravity, config):
  tol = config.tol(com.dtype)
  g_norm = jnp.linalg.norm(gravity)
  g_hat = gravity / g_norm
  W = jax.lax.stop_gradient(cones.wrench_matrix(contacts, com))
  t, status, has_t = jax.vmap(_robustness_one, in_axes=(0, None, None, None))(W, g_hat, tol, config)
  cap = mass * g_norm
  feasible_free = (status == simplex.OPTIMAL) & ~has_t  # W 1 = 0: b does not enter, any b works
  value = jnp.where(status == simplex.OPTIMAL, jnp.clip(t * cap, -cap, cap), 0.0)
  value = jnp.where((status == simplex.UNBOUNDED) | feasible_free, cap, value)
  value = jnp.where(status == simplex.INFEASIBLE, -cap, value)
  none = ~jnp.any(contacts.mask, -1)
  return jnp.where(none, -cap, value), jnp.where(none, simplex.INFEASIBLE, status).astype(jnp.int32)


def _support_lp(W, g_hat, u, radius, tol, config: Config):
  """The support point of the static region in direction ``u (2,)``, about the origin of ``W``.

  CoM offsets ``x = t u + s w`` (``w`` = ``u`` turned by 90 degrees), with ``s =
  -radius + s'``, ``s' >= 0`` an extra column: static equilibrium of a CoM at
  ``x`` reads ``W beta = [-g_hat; g_hat x x]``, linear in ``(t, s')``, and
  ``max t`` is the support function ``h(u)``.
  """
  n = W.shape[-1]
  dt = W.dtype
  layout = simplex.Layout(n + 1)
  w = jnp.stack([-u[1], u[0]])
  lift = lambda y: jnp.concatenate([jnp.zeros(3, dt), jnp.cross(g_hat, jnp.concatenate([y, jnp.zeros(1, dt)]))])
  Du, Dw = lift(u), lift(w)
  b0 = jnp.concatenate([-g_hat, jnp.zeros(3, dt)]) - radius * Dw
  lp = simplex.init(jnp.concatenate([W, -Dw[:, None]], 1), -Du, b0, jnp.zeros(6, dt), 0.0, -1.0, tol)
  sol = simplex.solve(lp, layout, tol, config.max_iterations, config.bland_after)
  t, _ = simplex.t_value(sol.lp, layout)
  s = -radius + simplex.primal_values(sol.lp, layout)[n]
  ok = (sol.status == simplex.OPTIMAL) & sol.lp.has_t
  return t, t * u + s * w, sol.status, ok


def _dedupe(x, keep, eps):
  """Compacts the kept points ``x (V, 2)`` of a convex polygon, dropping repeats and collinear ones.

  A point goes if it is within ``eps`` of its predecessor (cyclically) or of
  the chord between its neighbours (a vertex of the lifted LP polytope often
  projects into an edge of the region).
  """
  i = jnp.arange(x.shape[0])

  def compact(x, keep):
    return x[jnp.argsort(~keep, stable=True)], jnp.sum(keep).astype(jnp.int32)

  x, n = compact(x, keep)
  near = lambda y: jnp.linalg.norm(x - y, axis=-1) <= eps
  drop = ((i >= 1) & near(jnp.roll(x, 1, axis=0))) | ((i == n - 1) & (n > 1) & near(x[0]))
  x, n = compact(x, (i < n) & ~drop)
  prev = x[jnp.where(i == 0, n - 1, i - 1)]
  nxt = x[jnp.where(i + 1 < n, i + 1, 0)]
  e = nxt - prev
  le = jnp.linalg.norm(e, axis=-1)
  off = jnp.abs(e[:, 0] * (x - prev)[:, 1] - e[:, 1] * (x - prev)[:, 0]) / jnp.where(le > 0, le, 1.0)
  return compact(x, (i < n) & ~((n >= 3) & (le > eps) & (off <= eps)))


def _support_one(W, g_hat, capacity: int, gap_tol, radius, tol, config: Config):
  """Bretl & Lall's iterative projection for one stance, in coordinates about ``W``'s origin.

  The slots hold support points in counter-clockwise order of their
  directions; edge ``i`` joins slot ``i`` to the next. Each step solves the LP
  in the outward normal of the edge farthest from the outer approximation:
  either the new support point splits that edge, or the edge's own line is a
  supporting line and the edge is final (exact).
  """
  dt = W.dtype
  eps = _eps(dt)
  same = max(0.1 * gap_tol, 100 * float(jnp.finfo(dt).eps) * (1 + radius))  # [m] one point
  lp = lambda u: _support_lp(W, g_hat, u, radius, tol, config)
  ang0 = jnp.arange(4, dtype=dt) * (jnp.pi / 2)
  u0 = jnp.stack([jnp.cos(ang0), jnp.sin(ang0)], -1)
  h0, x0, st0, ok0 = jax.vmap(lp)(u0)
  slots = jnp.arange(capacity)
  pad = lambda a, fill: jnp.concatenate([a, jnp.full((capacity - 4,) + a.shape[1:], fill, a.dtype)])
  init = dict(u=pad(u0, 0.0), h=pad(h0, 0.0), x=pad(x0, 0.0), ok=pad(ok0, False), fin=jnp.zeros(capacity, bool),
              n=jnp.asarray(4, jnp.int32), it=jnp.asarray(0, jnp.int32), fail=jnp.any(st0 == simplex.MAX_STEPS),
              done=jnp.asarray(False))

  def gaps(c):
    i = slots
    j = jnp.where(i + 1 < c["n"], i + 1, 0)
    ui, uj, hi, hj, xi, xj = c["u"], c["u"][j], c["h"], c["h"][j], c["x"], c["x"][j]
    det = ui[:, 0] * uj[:, 1] - ui[:, 1] * uj[:, 0]
    # The outer vertex: where the two supporting lines meet.
    o = jnp.stack([hi * uj[:, 1] - hj * ui[:, 1], ui[:, 0] * hj - uj[:, 0] * hi], -1) / jnp.where(
        det > eps, det, 1.0)[:, None]
    e = xj - xi
    le = jnp.sqrt(jnp.sum(e * e, -1))
    normal = jnp.stack([e[:, 1], -e[:, 0]], -1) / jnp.where(le > 0, le, 1.0)[:, None]
    g = jnp.where(le > same, jnp.sum((o - xi) * normal, -1), jnp.linalg.norm(o - xi, axis=-1))
    # Lines at 180 degrees or more never meet: that edge is not refined
    # (only possible next to an unbounded direction, which ends the search).
    live = (i < c["n"]) & c["ok"] & c["ok"][j] & (det > eps) & ~c["fin"]
    return jnp.where(live, jnp.maximum(g, 0.0), 0.0), normal

  def body(c):
    g, normal = gaps(c)
    k = jnp.argmax(g)
    go = (g[k] > gap_tol) & (c["n"] < capacity)
    u = normal[k]
    h, x, st, ok = lp(u)
    final = ok & (h - u @ c["x"][k] <= same)
    at = k + 1
    shape = lambda m, arr: m.reshape((-1,) + (1,) * (arr.ndim - 1))
    ins = lambda arr, new: jnp.where(shape(slots == at, arr), new,
                                     jnp.where(shape(slots > at, arr), jnp.roll(arr, 1, axis=0), arr))
    split = dict(c, u=ins(c["u"], u), h=ins(c["h"], h), x=ins(c["x"], x), ok=ins(c["ok"], ok),
                 fin=ins(c["fin"], False), n=c["n"] + 1)
    closed = dict(c, fin=c["fin"] | (slots == k))
    nc = jax.tree_util.tree_map(lambda a, b: jnp.where(final, a, b), closed, split)
    nc = dict(nc, it=c["it"] + 1, fail=c["fail"] | (st == simplex.MAX_STEPS))
    stop = dict(c, done=jnp.asarray(True))
    return jax.tree_util.tree_map(lambda a, b: jnp.where(go, a, b), nc, stop)

  empty = ~jnp.any(ok0) & jnp.all(st0 == simplex.INFEASIBLE)
  # Every step adds a slot or closes an edge: at most 2 capacity steps.
  c = jax.lax.while_loop(lambda c: ~c["done"] & ~empty & (c["it"] < 2 * capacity), body, init)
  g, _ = gaps(c)
  gap = jnp.where(empty, 0.0, jnp.max(g))
  # Support points of neighbouring directions often coincide: keep one.
  x, count = _dedupe(c["x"], (slots < c["n"]) & c["ok"], same)
  unbounded = jnp.any((slots < c["n"]) & (~c["ok"]) & ~empty) & ~c["fail"]
  status = jnp.where(empty, PolygonStatus.EMPTY,
                     jnp.where(c["fail"], PolygonStatus.LP_FAILED,
                               jnp.where(unbounded, PolygonStatus.UNBOUNDED,
                                         jnp.where(gap > gap_tol, PolygonStatus.CAPACITY, PolygonStatus.OK))))
  return x, jnp.where(empty, 0, count), gap, status


def support_polygon(contacts: Contacts, gravity=(0.0, 0.0, -9.81), *, capacity: int = 64, tol: float = 1e-5,
                    radius: float = 10.0, config: Config = Config()) -> Polygon:
  """The static-equilibrium support polygon of a multi-contact stance (Bretl & Lall 2008).

  The set of CoM ground positions at which the contact forces (in the
  linearized cones) can hold the robot still. With vertical gravity it does not
  depend on the CoM height or on the mass. Computed by iterative projection:
  support-function LPs in 4 axis directions, then repeatedly in the outward
  normal of the inner polygon's edge farthest from the outer polygon (the
  supporting lines), until that distance is at most ``tol`` or ``capacity``
  vertices are used. Each LP is one :func:`capjax.simplex.solve`.

  Args:
    contacts: leading dims ``...``, capacity ``K``.
    gravity: ``(3,)`` [m/s^2]; the polygon is that of CoMs at the height of the
      contacts' centroid (the height matters only for non-vertical gravity).
    capacity: vertex capacity ``V`` (static), >= 4.
    tol: target for ``Polygon.gap`` [m].
    radius: search half-width around the contacts' centroid [m]; an
      unbounded region is reported as ``PolygonStatus.UNBOUNDED``.
    config: LP tolerance and pivot cap.

  Returns:
    A :class:`Polygon` of capacity ``V``. In the coplanar case with enough
    friction it is the convex hull of the contact points.
  """
  _check_contacts(contacts)
  if capacity < 4:
    raise ValueError(f"capacity must be >= 4, got {capacity}")
  if not tol > 0 or not radius > 0:
    raise ValueError(f"tol and radius must be > 0, got tol={tol}, radius={radius}")
  dt = _dtype(contacts.points)
  batch = tuple(jnp.broadcast_shapes(contacts.points.shape[:-2], contacts.mask.shape[:-1]))
  kf = _flat_contacts(contacts, batch, dt)
  poly = _support_flat(kf, jnp.asarray(gravity, dt), capacity, float(tol), float(radius), config)
  return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), poly)


@functools.partial(jax.jit, static_argnames=("capacity", "tol", "radius", "config"))
def _support_flat(contacts: Contacts, gravity, capacity, tol, radius, config) -> Polygon:
  lp_tol = config.tol(contacts.points.dtype)
  g_hat = gravity / jnp.linalg.norm(gravity)
  m = contacts.mask.astype(contacts.points.dtype)
  centre = jnp.sum(contacts.points * m[..., None], -2) / jnp.maximum(jnp.sum(m, -1), 1.0)[..., None]
  W = jax.lax.stop_gradient(cones.wrench_matrix(contacts, centre))
  one = functools.partial(_support_one, g_hat=g_hat, capacity=capacity, gap_tol=tol, radius=radius, tol=lp_tol,
                          config=config)
  x, count, gap, status = map_chunks(jax.vmap(one), (W,), config.chunk())
  none = ~jnp.any(contacts.mask, -1)
  count = jnp.where(none, 0, count)
  status = jnp.where(none, PolygonStatus.EMPTY, status)
  return _pack(x + centre[:, None, :2], count, gap, status)


# ----------------------------------------------------------------------------
# The baseline margins
# ----------------------------------------------------------------------------


def capture_point_margin(com, com_vel, contacts: Contacts, region: str = "convex_hull", gravity=(0.0, 0.0, -9.81), *,
                         height=None, polygon: Optional[Polygon] = None, empty_value: float = 1e3,
                         **polygon_options):
  """Signed distance from the capture point to a region's boundary, positive inside [m].

  The paper's two capture-point baselines: ``region="convex_hull"`` (the
  contact points' ground projection) and ``region="support_polygon"`` (the
  multi-contact support polygon, :func:`support_polygon`). A fall is
  predicted where the margin is <= 0.

  Args:
    com, com_vel: ``(..., 3)``; contacts: leading dims broadcastable to ``...``.
    region: one of :data:`REGIONS`.
    gravity: ``(3,)`` [m/s^2].
    height: the capture point's CoM height (default :func:`capture_height`).
    polygon: a precomputed region (e.g. one support polygon shared by many
      states of the same stance); overrides ``region``.
    empty_value: margin ``-empty_value`` where the region is empty (no
      active contact, or no static equilibrium anywhere).
    polygon_options: passed to :func:`support_polygon`.

  Returns:
    ``(...)`` [m], finite.
  """
  if polygon is None:
    if region not in REGIONS:
      raise ValueError(f"region must be one of {REGIONS}, got {region!r}")
    polygon = convex_hull(contacts) if region == "convex_hull" else support_polygon(contacts, gravity,
                                                                                   **polygon_options)
  cp = capture_point(com, com_vel, contacts, gravity, height=height)
  return polygon_signed_distance(cp, polygon, empty_value)
