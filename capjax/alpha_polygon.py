"""The ``(alpha, ddalpha)`` polygon of the paper's Fig. 2 (eq. 11), and the walks along its bounds (no drawing).

For one state: the feasible CoM accelerations along the velocity direction
``v`` as a function of the distance ``alpha`` travelled along it, bounded by
``ddalpha_min(alpha)`` and ``ddalpha_max(alpha)`` (:func:`alpha_polygon`), and
the trajectory the algorithm integrates along those bounds in the phase plane
``(alpha, dalpha)`` (:func:`walk`). Results are NumPy arrays;
:mod:`capjax.plot` draws them.

**How the polygon is computed.** The engine does not keep the pieces of
``ddalpha_min`` it walks, so :func:`alpha_polygon` solves LP (25) again, with
the engine's own tableau simplex (:func:`capjax.simplex.solve`), at every point
of a grid of ``alpha`` and for both bounds. Each optimal basis gives the line
``beta + gamma alpha`` of the piece through that point: the LP's dual solution
is feasible for every ``alpha``, so that line is a global minorant of the convex
``ddalpha_min`` (a majorant of the concave ``ddalpha_max``) that touches it
there. Runs of grid points on one line are one piece, and adjacent pieces meet
where their lines cross. A piece shorter than the grid step can hide between
two runs: where the two runs' lines do not cross between them, the gap's
midpoint is sampled, and where they do, the crossing is sampled (a new line
there is a missed piece), until every pair of adjacent runs meets at a sampled
crossing. The pieces are then those of the LP to its tolerance (the tests
check them against the SciPy oracle's LPs). The ends of the feasible interval
are refined to 1e-9 m. Everything is computed within ``alpha_range``: an
interval that goes on beyond it (the feasible one, or ``S``) is cut there.
"""

from __future__ import annotations

import functools
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from capjax import integrate, simplex
from capjax.capturability import walk_lp_data
from capjax.types import GRAVITY, Config, Contacts

__all__ = ["Envelope", "AlphaPolygon", "Walk", "alpha_polygon", "walk"]

_GRAVITY = GRAVITY
#: Rounds of :func:`alpha_polygon`'s search for pieces the grid missed (and of its end refinements).
_MAX_ROUNDS = 30
#: Resolution of the ends of the feasible interval [m] (relative to 1 + |alpha|).
_END_TOL = 1e-9


def _np(x):
  return np.asarray(jax.device_get(x))



class Envelope(NamedTuple):
  """One bound of the polygon, ``ddalpha_min`` or ``ddalpha_max``: piecewise linear in alpha.

  On piece ``i`` (``breaks[i] <= alpha <= breaks[i + 1]``) the bound is
  ``beta_i + gamma_i alpha`` (eq. 13), ``alpha`` measured from the initial CoM.

  Attributes:
    breaks: ``(P + 1,)`` the piece ends [m], increasing; the first and last are
      the ends of the feasible interval (or of the computed range).
    lines: ``(P, 2)`` ``(beta_i [m/s^2], gamma_i [1/s^2])`` of each piece.
    unbounded: the bound is infinite (``-inf`` for ``ddalpha_min``, ``+inf`` for
      ``ddalpha_max``) on the whole feasible interval; ``lines`` is then empty.
      (A ray of the LP does not depend on alpha, so it is all or nothing.)
    sign: ``-1`` for ``ddalpha_min``, ``+1`` for ``ddalpha_max`` (the sign of its
      infinite value).
  """

  breaks: np.ndarray
  lines: np.ndarray
  unbounded: bool
  sign: int

  def __call__(self, alpha) -> np.ndarray:
    """The bound at ``alpha`` ``(...)`` [m/s^2]; ``nan`` outside the feasible interval."""
    x = np.asarray(alpha, float)
    if self.breaks.size == 0:
      return np.full(x.shape, np.nan)
    inside = (x >= self.breaks[0]) & (x <= self.breaks[-1])
    if self.unbounded:
      return np.where(inside, self.sign * np.inf, np.nan)
    i = np.clip(np.searchsorted(self.breaks, x, side="right") - 1, 0, len(self.lines) - 1)
    return np.where(inside, self.lines[i, 0] + self.lines[i, 1] * x, np.nan)

  def segment(self, start: float, stop: float, n: int = 2):
    """``(alpha, value)`` of the bound from ``start`` to ``stop`` [m], its breakpoints included."""
    inner = self.breaks[(self.breaks > start) & (self.breaks < stop)]
    x = np.unique(np.concatenate([np.linspace(start, stop, n), inner]))
    return x, self(x)


class AlphaPolygon(NamedTuple):
  """The ``(alpha, ddalpha)`` polygon of one state (the paper's Fig. 2, eq. 11).

  Attributes:
    alpha: ``(n,)`` where the bounds were sampled [m]: the grid's feasible
      points, the refined ends and the piece ends.
    ddalpha_min, ddalpha_max: ``(n,)`` the bounds there [m/s^2] (``-inf`` /
      ``+inf`` where unbounded).
    lower, upper: the :class:`Envelope` of ``ddalpha_min`` and of ``ddalpha_max``.
    feasible: ``(2,)`` the alphas with a feasible acceleration [m] (``nan``
      when none in the range; a range end where the polygon goes on).
    closed: ``(2,)`` bool: that end of the feasible interval lies inside the
      range (the polygon really ends there: C2 beyond it).
    static: ``(2,)`` the static interval ``S = [s_min, s_max]`` [m] (where
      ``ddalpha = 0`` is feasible; ``nan`` when empty; cut at the range's ends).
    speed: initial speed ``dalpha(0) = |com_vel|`` [m/s].
    direction: ``(3,)`` the unit velocity direction ``v``.
    alpha_range: ``(2,)`` the computed range [m].
  """

  alpha: np.ndarray
  ddalpha_min: np.ndarray
  ddalpha_max: np.ndarray
  lower: Envelope
  upper: Envelope
  feasible: np.ndarray
  closed: np.ndarray
  static: np.ndarray
  speed: float
  direction: np.ndarray
  alpha_range: np.ndarray


@functools.partial(jax.jit, static_argnames=("max_steps", "bland_after"))
def _bounds_at(W, a, b0, b1, alphas, g_norm, tol, max_steps, bland_after):
  """``ddalpha_min`` and ``ddalpha_max`` at each of ``alphas (n,)``: value, slope, LP status, each ``(2, n)``."""
  layout = simplex.Layout(W.shape[1])

  def one(alpha, sigma):
    # LP (25) at theta = alpha is the LP at theta = 0 of b0 + alpha b1 (simplex.solve
    # works at 0); the b1 column the tableau carries gives the slope of the basis' line.
    lp = simplex.init(W, a, b0 + alpha * b1, b1, 0.0, sigma, tol)
    sol = simplex.solve(lp, layout, tol, max_steps, bland_after)
    beta, gamma = simplex.t_value(sol.lp, layout)
    return g_norm * beta, g_norm * gamma, sol.status

  per_bound = lambda sigma: jax.vmap(one, in_axes=(0, None))(alphas, sigma)
  return jax.vmap(per_bound)(jnp.array([1.0, -1.0], W.dtype))


def _lp_data(com, com_vel, contacts: Contacts, gravity):
  """LP (25) of one state as the engine builds it, in units where ``|g| = 1``, moments about ``com``."""
  com = jnp.asarray(com)
  dt = com.dtype if jnp.issubdtype(com.dtype, jnp.floating) else jnp.result_type(float)
  com, com_vel, g = com.astype(dt), jnp.asarray(com_vel, dt), jnp.asarray(gravity, dt)
  speed = float(jnp.linalg.norm(com_vel))
  if not speed > 0:
    raise ValueError("the (alpha, ddalpha) polygon lies along the CoM velocity; a state at rest has none")
  v = com_vel / speed
  g_norm = jnp.linalg.norm(g)
  g_hat = g / g_norm
  c = Contacts(points=jnp.asarray(contacts.points, dt), normals=jnp.asarray(contacts.normals, dt),
               mu=jnp.asarray(contacts.mu, dt), mask=jnp.asarray(contacts.mask, bool),
               tangents=None if contacts.tangents is None else jnp.asarray(contacts.tangents, dt))
  return walk_lp_data(c, com, v, g_hat), g_norm, speed, _np(v), dt


def _feasible(status):
  return (status == simplex.OPTIMAL) | (status == simplex.UNBOUNDED)


def _refine_end(solve, inside: float, outside: float):
  """Samples nearest the end of the feasible interval between ``inside`` (feasible) and ``outside`` (not).

  Grids of ``solve.n`` points between the last feasible and the first
  infeasible sample, until they are at most :data:`_END_TOL` apart.
  """
  kept = []
  for _ in range(_MAX_ROUNDS):
    if abs(outside - inside) <= _END_TOL * (1.0 + abs(inside)):
      break
    xs = np.linspace(inside, outside, solve.n)
    val, slope, status = solve(xs)
    ok = _feasible(status[0])
    if not ok[0]:
      break
    k = int(np.argmin(ok)) - 1 if not ok.all() else len(xs) - 1  # the last feasible one from `inside`
    kept.append((xs[:k + 1], val[:, :k + 1], slope[:, :k + 1], status[:, :k + 1]))
    if k + 1 >= len(xs):
      break
    inside, outside = xs[k], xs[k + 1]
  return kept


def _runs(alpha, value, slope, rel_tol):
  """Consecutive samples on one line: ``(starts, ends, lines (R, 2))``, ``lines`` as ``(beta, gamma)``."""
  beta = value - slope * alpha
  same = ((np.abs(np.diff(beta)) <= rel_tol * (1.0 + np.abs(beta[1:])))
          & (np.abs(np.diff(slope)) <= rel_tol * (1.0 + np.abs(slope[1:]))))
  starts = np.concatenate([[0], np.flatnonzero(~same) + 1])
  ends = np.concatenate([starts[1:] - 1, [alpha.size - 1]])
  return starts, ends, np.stack([beta[starts], slope[starts]], -1)


def _crossing(lines, r, lo, hi):
  """Where the lines of runs ``r`` and ``r + 1`` cross, or ``nan`` outside ``[lo, hi]``."""
  (b0, g0), (b1, g1) = lines[r], lines[r + 1]
  x = (b1 - b0) / (g0 - g1) if g0 != g1 else np.nan
  return x if lo <= x <= hi else np.nan


def _unresolved(alpha, value, slope, status, rel_tol, min_length):
  """Points to sample next so that no piece between two runs of samples is missed.

  Consecutive runs ``r``, ``r + 1`` on lines ``L1``, ``L2`` are adjacent pieces
  exactly when ``L1`` and ``L2`` cross in the gap between the runs and the
  bound there equals them. A sample at the crossing checks it: its line is
  ``L1`` or ``L2`` (then the runs meet at a sample, and the pair is done) or a
  new one (a piece was missed; its own crossings come next). A crossing outside
  the gap means a missed piece: the gap's midpoint is sampled. A gap shorter
  than ``min_length`` is left alone.
  """
  if alpha.size < 2 or np.any(status == simplex.UNBOUNDED):
    return np.zeros(0)
  starts, ends, lines = _runs(alpha, value, slope, rel_tol)
  out = []
  for r in range(len(starts) - 1):
    lo, hi = alpha[ends[r]], alpha[starts[r + 1]]
    x = _crossing(lines, r, lo, hi)
    at_sample = np.isfinite(x) and min(x - lo, hi - x) <= 1e-9 * (1.0 + abs(x))
    if hi - lo > min_length and not at_sample:
      out.append(x if np.isfinite(x) else 0.5 * (lo + hi))
  return np.asarray(out, float)


def _envelope(alpha, value, slope, status, sign: int, rel_tol: float, min_length: float) -> Envelope:
  """The pieces of one bound from its samples (increasing ``alpha``, all feasible).

  Pieces shorter than ``min_length`` [m] are dropped.
  """
  if alpha.size == 0:
    return Envelope(np.zeros(0), np.zeros((0, 2)), False, sign)
  if np.any(status == simplex.UNBOUNDED):
    return Envelope(np.array([alpha[0], alpha[-1]]), np.zeros((0, 2)), True, sign)
  starts, ends, lines = _runs(alpha, value, slope, rel_tol)
  breaks = [alpha[0]]
  for r in range(len(starts) - 1):
    lo, hi = alpha[ends[r]], alpha[starts[r + 1]]
    x = _crossing(lines, r, lo, hi)
    breaks.append(x if np.isfinite(x) else 0.5 * (lo + hi))
  breaks = np.asarray(breaks + [alpha[-1]], float)
  # A refined end sample lies within the refinement's resolution of a corner of
  # the polygon, and its basis may be the corner's other edge: a piece of
  # (nearly) zero length, dropped.
  keep = np.diff(breaks) > min_length
  if not keep.any():
    keep[np.argmax(np.diff(breaks))] = True
  return Envelope(np.concatenate([breaks[:1], breaks[1:][keep]]), lines[keep], False, sign)


def _superlevel(env: Envelope):
  """``[lo, hi]`` where ``sign * bound >= 0`` (``ddalpha_min <= 0`` / ``ddalpha_max >= 0``), or ``None``.

  ``sign * bound`` is concave, so the set is one interval.
  """
  if env.breaks.size == 0:
    return None
  if env.unbounded:
    return env.breaks[0], env.breaks[-1]
  lo, hi = np.inf, -np.inf
  for (x0, x1), (beta, gamma) in zip(zip(env.breaks[:-1], env.breaks[1:]), env.lines):
    f = lambda x: env.sign * (beta + gamma * x)
    v0, v1 = f(x0), f(x1)
    if v0 < 0 and v1 < 0:
      continue
    root = -beta / gamma if gamma != 0 else x0
    lo = min(lo, x0 if v0 >= 0 else root)
    hi = max(hi, x1 if v1 >= 0 else root)
  return (lo, hi) if lo <= hi else None


def _default_range(com, contacts: Contacts):
  """``(-R, R)``, R = 1.5 x the largest lever arm of an active contact, in [0.5, 5] m."""
  p = _np(contacts.points)[_np(contacts.mask).astype(bool)]
  reach = float(np.max(np.linalg.norm(p - _np(com), axis=-1), initial=0.0))
  r = float(np.clip(1.5 * reach, 0.5, 5.0))
  return -r, r


def alpha_polygon(com, com_vel, contacts: Contacts, gravity=_GRAVITY, *, alpha_range=None, n: int = 201,
                  config: Config = Config()) -> AlphaPolygon:
  """The ``(alpha, ddalpha)`` polygon of one state, its bounds' pieces and its static interval.

  Solves LP (25) for ``ddalpha_min`` and ``ddalpha_max`` with the engine's simplex
  on ``n`` grid points of ``alpha_range`` (see the module docstring).

  Args:
    com: ``(3,)`` CoM position [m]; com_vel: ``(3,)`` CoM velocity [m/s], nonzero.
    contacts: :class:`capjax.Contacts` of one state, ``(K, ...)``.
    gravity: ``(3,)`` [m/s^2].
    alpha_range: ``(lo, hi)`` [m]; default ``+-1.5`` times the largest lever arm
      (clipped to 0.5-5 m).
    n: grid points (one compiled program per ``n`` and contact capacity).
    config: the engine settings whose tolerance and pivot caps are used.

  Returns:
    An :class:`AlphaPolygon` (NumPy arrays).
  """
  (W, a, b0, b1), g_norm, speed, v, dt = _lp_data(com, com_vel, contacts, gravity)
  lo, hi = _default_range(com, contacts) if alpha_range is None else (float(alpha_range[0]), float(alpha_range[1]))
  tol = config.tol(dt)

  def solve(xs):
    """Both bounds at ``xs (m,)``, in calls of ``n`` points (one compiled program)."""
    m = len(xs)
    padded = np.concatenate([xs, np.full(-m % n, xs[-1])])
    outs = [_bounds_at(W, a, b0, b1, jnp.asarray(chunk, dt), g_norm, tol, config.max_iterations, config.bland_after)
            for chunk in padded.reshape(-1, n)]
    return tuple(np.concatenate([_np(o[j]) for o in outs], axis=1)[:, :m] for j in range(3))

  solve.n = n
  xs = np.linspace(lo, hi, n)
  val, slope, status = solve(xs)
  ok = _feasible(status[0])
  parts = [(xs[ok], val[:, ok], slope[:, ok], status[:, ok])]
  closed = np.zeros(2, bool)
  if ok.any():
    first, last = np.flatnonzero(ok)[[0, -1]]
    if first > 0:  # the polygon starts inside the range
      parts += _refine_end(solve, xs[first], xs[first - 1])
      closed[0] = True
    if last < n - 1:
      parts += _refine_end(solve, xs[last], xs[last + 1])
      closed[1] = True
  rel_tol = 1e-6 if dt == jnp.float64 else 1e-3
  # Pieces shorter than this are artefacts of the refined ends (see _envelope).
  min_length = 10.0 * _END_TOL * (1.0 + max(abs(lo), abs(hi)))

  def merged():
    x = np.concatenate([p[0] for p in parts])
    order = np.argsort(x, kind="stable")
    x, keep = np.unique(x[order], return_index=True)
    return (x, *(np.concatenate([p[j] for p in parts], axis=1)[:, order][:, keep] for j in (1, 2, 3)))

  x, val, slope, status = merged()
  # Sample where pieces may have been missed, until every pair of adjacent runs is checked.
  for _ in range(_MAX_ROUNDS):
    new = np.concatenate([_unresolved(x, val[k], slope[k], status[k], rel_tol, min_length) for k in (0, 1)])
    if not new.size:
      break
    new = np.unique(new)
    parts.append((new, *solve(new)))
    x, val, slope, status = merged()
  lower = _envelope(x, val[0], slope[0], status[0], -1, rel_tol, min_length)
  upper = _envelope(x, val[1], slope[1], status[1], +1, rel_tol, min_length)
  # S: ddalpha = 0 feasible, i.e. ddalpha_min <= 0 <= ddalpha_max (Appendix A).
  a_min, a_max = _superlevel(lower), _superlevel(upper)
  static = np.full(2, np.nan)
  if a_min is not None and a_max is not None and max(a_min[0], a_max[0]) <= min(a_min[1], a_max[1]):
    static = np.array([max(a_min[0], a_max[0]), min(a_min[1], a_max[1])])
  samples = np.unique(np.concatenate([x, lower.breaks, upper.breaks]))
  feasible = np.array([x[0], x[-1]]) if x.size else np.full(2, np.nan)
  return AlphaPolygon(alpha=samples, ddalpha_min=lower(samples), ddalpha_max=upper(samples), lower=lower, upper=upper,
                      feasible=feasible, closed=closed, static=static, speed=speed, direction=v,
                      alpha_range=np.array([lo, hi]))


class Walk(NamedTuple):
  """A trajectory in the phase plane ``(alpha, dalpha)`` along one bound of the polygon.

  Attributes:
    alpha: ``(m,)`` [m] and dalpha: ``(m,)`` [m/s], sampled along the walk.
    piece_alpha, piece_dalpha: ``(q,)`` where each integrated linear piece
      starts, and the walk's end [m], [m/s].
    stopped: the speed reached 0 (C3 for ``ddalpha_min``, C3.2.2 for ``ddalpha_max``).
    bound: ``"min"`` (Algorithm 1) or ``"max"`` (Algorithm 2).
  """

  alpha: np.ndarray
  dalpha: np.ndarray
  piece_alpha: np.ndarray
  piece_dalpha: np.ndarray
  stopped: bool
  bound: str


def walk(polygon: AlphaPolygon, bound: str = "min", until: Optional[float] = None, samples: int = 32) -> Walk:
  """Integrates ``ddalpha = ddalpha_min(alpha)`` (or ``ddalpha_max``) from ``alpha = 0``, ``dalpha = |com_vel|``.

  Each linear piece is integrated in closed form: the energy
  ``dalpha^2 = dalpha_0^2 + 2 a_0 u + gamma u^2`` (``u`` the distance into the
  piece, ``a_0`` the acceleration at its start) and the engine's stop distance
  (:func:`capjax.integrate.stop_distance`). The walk ends where the speed
  reaches 0, at ``until`` [m] (default: the end of the polygon or of the
  range) or at the end of the polygon. It does not apply Algorithm 1's C1
  test: past a C1 point the speed grows again, which is what C1 predicts (the
  figures draw that part dashed).

  Args:
    polygon: from :func:`alpha_polygon`.
    bound: ``"min"`` or ``"max"``.
    until: where to stop [m] (e.g. ``s_min`` for Algorithm 2).
    samples: points per piece.
  """
  env = polygon.lower if bound == "min" else polygon.upper
  d0 = polygon.speed
  empty = Walk(np.zeros(1), np.array([d0]), np.zeros(1), np.array([d0]), False, bound)
  if env.breaks.size == 0 or not env.breaks[0] <= 0.0 <= env.breaks[-1]:
    return empty  # no feasible acceleration at the start (C2)
  if env.unbounded:  # infinite deceleration: the CoM stops at once
    stops = bound == "min"
    return Walk(np.zeros(2), np.array([d0, 0.0 if stops else d0]), np.zeros(2), np.array([d0, 0.0 if stops else d0]),
                stops, bound)
  end = env.breaks[-1] if until is None else min(until, env.breaks[-1])
  xs, vs, px, pv = [np.zeros(1)], [np.array([d0])], [0.0], [d0]
  alpha, e, stopped = 0.0, d0 * d0, False
  for (x0, x1), (beta, gamma) in zip(zip(env.breaks[:-1], env.breaks[1:]), env.lines):
    if x1 <= alpha:  # a piece behind the start
      continue
    a0 = beta + gamma * alpha  # the acceleration at the piece's start [m/s^2]
    u_stop, stops = (float(r) for r in integrate.stop_distance(np.sqrt(e), a0, gamma))
    length = max(min(x1, end) - alpha, 0.0)
    stopped = bool(stops) and u_stop <= length
    du = u_stop if stopped else length
    u = np.linspace(0.0, du, samples)[1:]
    if gamma != 0 and 0 < -a0 / gamma < du:  # where ddalpha = 0: the speed's extremum (C1's point)
      u = np.sort(np.append(u, -a0 / gamma))
    e_u = np.maximum(e + (2.0 * a0 + gamma * u) * u, 0.0)
    if stopped:
      e_u[-1] = 0.0
    xs.append(alpha + u)
    vs.append(np.sqrt(e_u))
    alpha, e = alpha + du, float(e_u[-1]) if u.size else e
    px.append(alpha)
    pv.append(np.sqrt(e))
    if stopped or alpha >= end:
      break
  return Walk(np.concatenate(xs), np.concatenate(vs), np.asarray(px), np.asarray(pv), stopped, bound)


def _walks_for(polygon: AlphaPolygon):
  """The walks of Fig. 3: the min-walk, and the max-walk up to ``s_min`` when the min-walk stopped before S."""
  lo = walk(polygon, "min")
  s_min = polygon.static[0]
  if lo.stopped and np.isfinite(s_min) and lo.alpha[-1] < s_min:
    return lo, walk(polygon, "max", until=s_min)
  return (lo,)
