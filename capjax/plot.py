"""Figures of the capturability geometry (opt-in: ``import capjax.plot`` imports matplotlib).

What the paper draws, for one state or a batch:

* the contacts and their linearized friction cones in 3-D
  (:func:`plot_contacts_3d`), and the top view of the support polygon and the
  capture point (:func:`plot_support_polygon`);
* the ``(alpha, ddalpha)`` polygon of Fig. 2 (eq. 11): the feasible CoM
  accelerations along the velocity direction ``v`` as a function of the distance
  travelled along it, bounded by ``ddalpha_min(alpha)`` and ``ddalpha_max(alpha)``
  (:func:`alpha_polygon` computes it, :func:`plot_alpha_polygon` draws it), and
  the trajectory the algorithm integrates along those bounds in the phase plane
  ``(alpha, dalpha)`` (:func:`walk`, :func:`plot_phase`); :func:`plot_algorithm`
  does all of it for one state;
* the decision tree of Fig. 3 with the branch each state took
  (:func:`plot_decision`, :func:`plot_status_counts`);
* series the notebooks and studies show: a quantity over time per rollout
  (:func:`plot_over_time`), the margin along a push (:func:`plot_margin_along`),
  the contact-placement objective (:func:`plot_contact_search`), and a drawing
  of a MuJoCo scene from its geoms where no renderer is available
  (:func:`plot_mujoco_scene`).

Every ``plot_*`` function draws one thing on ``ax`` (a new figure when ``None``)
and returns the Axes; every axis it draws is labelled with its unit and every
Axes gets a title that says what it shows. Computations return NumPy results
and draw nothing, so they can be tested and reused.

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
from typing import NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from capjax import baselines, cones, integrate, simplex
from capjax.capturability import capturability, walk_lp_data
from capjax.types import GRAVITY, Config, Contacts, Result, Status

__all__ = [
    "Envelope", "AlphaPolygon", "Walk", "alpha_polygon", "walk",
    "plot_contacts_3d", "plot_support_polygon", "plot_alpha_polygon", "plot_phase", "plot_algorithm",
    "plot_decision", "plot_status_counts", "plot_over_time", "plot_margin_along", "plot_contact_search",
    "plot_mujoco_scene", "decision_path", "close", "ALPHA_LABEL", "DDALPHA_LABEL", "DALPHA_LABEL", "MARGIN_LABEL",
]

_GRAVITY = GRAVITY
#: Rounds of :func:`alpha_polygon`'s search for pieces the grid missed (and of its end refinements).
_MAX_ROUNDS = 30
#: Resolution of the ends of the feasible interval [m] (relative to 1 + |alpha|).
_END_TOL = 1e-9
_MIN_COLOR, _MAX_COLOR, _S_COLOR = "tab:blue", "tab:orange", "tab:green"
#: Axis labels shared by the polygon's figures.
ALPHA_LABEL = "alpha: distance along v from the initial CoM [m]"
DDALPHA_LABEL = "ddalpha: CoM acceleration along v [m/s^2]"
DALPHA_LABEL = "dalpha: CoM speed along v [m/s]"
MARGIN_LABEL = "margin [>0: m/s^2 of deceleration left, <0: m/s not killed]"


def _axes(ax, figsize=(6.0, 4.5), projection=None):
  """``ax``, or the Axes of a new figure."""
  if ax is not None:
    return ax
  fig = plt.figure(figsize=figsize)
  return fig.add_subplot(projection=projection)


def _np(x):
  return np.asarray(jax.device_get(x))


def _one_state(contacts: Contacts, *arrays):
  """Host copies of one state's contacts (active ones only) and arrays; rejects batches."""
  points = _np(contacts.points)
  if points.ndim != 2:
    raise ValueError(f"one state at a time: contacts.points must be (K, 3), got {points.shape}; pick a state with "
                     "jax.tree_util.tree_map(lambda x: x[i], state)")
  keep = _np(contacts.mask).astype(bool)
  return (points[keep], _np(contacts.normals)[keep], _np(cones.generators(contacts))[keep],
          *[None if a is None else _np(a).reshape(-1) for a in arrays])


# ---------------------------------------------------------------------------
# The (alpha, ddalpha) polygon.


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


def _window(polygon: AlphaPolygon, walks: Sequence[Walk], result: Optional[Result]):
  """The alpha interval worth showing [m]: the start, the walks' ends, S and the engine's end, padded.

  The polygon's ends are included where they are near (within the span of the
  rest, plus 0.1 m): they matter where a walk runs into them (C2).
  """
  core = [0.0] + [w.alpha[-1] for w in walks] + list(polygon.static)
  if result is not None:
    core.append(float(result.alpha_end))
  core = np.asarray(core, float)
  core = np.clip(core[np.isfinite(core)], *polygon.alpha_range)
  lo, hi = core.min(), core.max()
  reach = (hi - lo) + 0.1
  ends = polygon.feasible[np.isfinite(polygon.feasible)]
  near = ends[(ends >= lo - reach) & (ends <= hi + reach)]
  lo, hi = min(lo, *near, lo), max(hi, *near, hi)
  pad = 0.08 * max(hi - lo, 0.05)
  return max(lo - pad, polygon.alpha_range[0]), min(hi + pad, polygon.alpha_range[1])


def _status_name(result: Optional[Result]) -> str:
  return "" if result is None else Status(int(result.status)).name


# ---------------------------------------------------------------------------
# Contacts, cones, support polygon.


def plot_contacts_3d(contacts: Contacts, com=None, com_vel=None, *, cone_length: float = 0.15,
                     velocity_time: float = 0.3, ax=None, title: Optional[str] = None):
  """The contact points, their normals and the 4 generators of each friction pyramid, in 3-D.

  Args:
    contacts: one state's :class:`capjax.Contacts`, ``(K, ...)`` (masked slots skipped).
    com: ``(3,)`` CoM position [m], drawn if given.
    com_vel: ``(3,)`` CoM velocity [m/s], drawn as the travel of ``velocity_time`` [s].
    cone_length: drawn length of normals and generators [m].
    ax: a 3-D Axes (``projection="3d"``) or ``None``.
  """
  ax = _axes(ax, (6.0, 5.5), "3d")
  points, normals, gens, com, com_vel = _one_state(contacts, com, com_vel)
  ax.scatter(*points.T, color="k", s=12, label="contact points")
  if points.size:
    g = gens.reshape(-1, 3) * cone_length
    base = np.repeat(points, gens.shape[1], axis=0)
    ax.quiver(*base.T, *g.T, color="tab:red", alpha=0.5, linewidth=0.8, arrow_length_ratio=0.0,
              label="friction-cone generators (4 per point)")
    ax.quiver(*points.T, *(normals * cone_length).T, color="k", linewidth=1.2, arrow_length_ratio=0.2,
              label="normals")
  pts = [points]
  if com is not None:
    ax.scatter(*com, color=_MIN_COLOR, s=60, marker="o", label="CoM")
    pts.append(com[None])
    if com_vel is not None:
      d = com_vel * velocity_time
      ax.quiver(*com, *d, color=_MIN_COLOR, linewidth=2, arrow_length_ratio=0.15,
                label=f"CoM velocity (travel in {velocity_time:g} s)")
      pts.append((com + d)[None])
  _equal_3d(ax, np.concatenate(pts + [points + normals * cone_length]))
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  ax.set_zlabel("z [m]")
  ax.set_title(title or f"{len(points)} contact points and their friction pyramids")
  ax.legend(loc="upper left", fontsize=7)
  return ax


def _equal_3d(ax, pts):
  """Equal scales on the three axes around the points ``(M, 3)``."""
  pts = np.asarray(pts, float).reshape(-1, 3)
  pts = pts[np.all(np.isfinite(pts), -1)]
  if not pts.size:
    return
  mid = 0.5 * (pts.min(0) + pts.max(0))
  r = 0.5 * max(float(np.max(pts.max(0) - pts.min(0))), 0.1)
  ax.set_xlim(mid[0] - r, mid[0] + r)
  ax.set_ylim(mid[1] - r, mid[1] + r)
  ax.set_zlim(mid[2] - r, mid[2] + r)
  ax.set_box_aspect((1, 1, 1))


def _polygon_xy(poly) -> np.ndarray:
  """The ``(count, 2)`` vertices of one :class:`capjax.Polygon`."""
  return _np(poly.vertices)[: int(poly.count)]


def plot_support_polygon(contacts: Contacts, com=None, com_vel=None, *, gravity=_GRAVITY, polygon=None, ax=None,
                         title: Optional[str] = None):
  """Top view: the contact points, their convex hull, the support polygon, the CoM and the capture point.

  The support polygon (:func:`capjax.support_polygon`) is the set of CoM ground
  positions that allow static equilibrium; the capture point is
  ``c_xy + dc_xy / omega`` (eq. 14, :func:`capjax.capture_point`). The legend
  gives the capture point's signed distance to both regions [m], positive
  inside (the paper's two baselines).

  Args:
    contacts: one state's :class:`capjax.Contacts` ``(K, ...)``.
    com: ``(3,)`` [m]; com_vel: ``(3,)`` [m/s] (the capture point needs both).
    polygon: a precomputed support polygon of these contacts.
  """
  ax = _axes(ax, (5.5, 5.0))
  points, *_ = _one_state(contacts)
  hull_poly = baselines.convex_hull(contacts)
  sp = polygon if polygon is not None else baselines.support_polygon(contacts, gravity)
  hull, sp_xy = _polygon_xy(hull_poly), _polygon_xy(sp)
  if len(sp_xy) >= 3:
    ax.fill(*sp_xy.T, color=_S_COLOR, alpha=0.25, label="support polygon (static equilibrium)")
  elif len(sp_xy):
    ax.plot(*sp_xy.T, color=_S_COLOR, lw=3, label="support polygon (degenerate)")
  if len(hull):
    closed = np.concatenate([hull, hull[:1]])
    ax.plot(*closed.T, "k--", lw=1, label="convex hull of the contacts")
  ax.scatter(points[:, 0], points[:, 1], color="k", s=14, zorder=3, label="contact points")
  if com is not None:
    com = _np(com).reshape(3)
    ax.scatter(*com[:2], color=_MIN_COLOR, marker="o", s=50, zorder=4, label="CoM (ground projection)")
    if com_vel is not None:
      com_vel = _np(com_vel).reshape(3)
      cp = _np(baselines.capture_point(com, com_vel, contacts, gravity))
      m_hull = float(baselines.capture_point_margin(com, com_vel, contacts, gravity=gravity, polygon=hull_poly))
      m_sp = float(baselines.capture_point_margin(com, com_vel, contacts, gravity=gravity, polygon=sp))
      ax.annotate("", xy=cp, xytext=com[:2], arrowprops=dict(arrowstyle="->", color=_MIN_COLOR))
      ax.scatter(*cp, color="tab:red", marker="*", s=160, zorder=5,
                 label=f"capture point: {m_hull:+.3f} m to hull, {m_sp:+.3f} m to support")
  ax.set_aspect("equal", adjustable="datalim")
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  ax.set_title(title or "top view: support polygon and capture point")
  ax.legend(loc="best", fontsize=7)
  return ax


# ---------------------------------------------------------------------------
# The polygon and the walks.


def plot_alpha_polygon(polygon: AlphaPolygon, walks: Sequence[Walk] = (), result: Optional[Result] = None, *,
                       ax=None, title: Optional[str] = None):
  """The ``(alpha, ddalpha)`` polygon (Fig. 2) with the parts of its bounds the walks rode.

  Draws the feasible region between ``ddalpha_min(alpha)`` and
  ``ddalpha_max(alpha)`` with their breakpoints, the static interval ``S`` on the
  ``ddalpha = 0`` axis, and each walk (from :func:`walk`) as a thick stretch of
  its bound from ``alpha = 0`` to where it ended, its pieces' starts marked.
  With ``result`` (the engine's :class:`capjax.Result` of the same state) the
  engine's ``alpha_end`` is marked.
  """
  ax = _axes(ax)
  x, lo, hi = polygon.alpha, polygon.ddalpha_min, polygon.ddalpha_max
  xmin, xmax = _window(polygon, walks, result)
  view = (x >= xmin) & (x <= xmax)
  finite = np.concatenate([lo[view][np.isfinite(lo[view])], hi[view][np.isfinite(hi[view])], [0.0]])
  y0, y1 = finite.min(), finite.max()
  pad = 0.1 * max(y1 - y0, 1.0)
  ylim = (y0 - pad, y1 + pad)
  clip = lambda y: np.clip(y, *ylim)
  ax.fill_between(x, clip(lo), clip(hi), where=np.isfinite(lo) | np.isfinite(hi), color="0.85",
                  label="feasible (alpha, ddalpha)")
  for env, y, color, name in ((polygon.lower, lo, _MIN_COLOR, "ddalpha_min(alpha)"),
                              (polygon.upper, hi, _MAX_COLOR, "ddalpha_max(alpha)")):
    suffix = " = -inf" if env.unbounded and env.sign < 0 else (" = +inf" if env.unbounded else "")
    ax.plot(x, clip(y), color=color, lw=1.2, label=name + suffix)
    inner = env.breaks[1:-1]
    if inner.size:
      ax.plot(inner, clip(env(inner)), "o", color=color, ms=3)
  s = polygon.static
  if np.all(np.isfinite(s)):
    ax.plot(s, [0.0, 0.0], color=_S_COLOR, lw=5, solid_capstyle="butt",
            label=f"S = [{s[0]:.3f}, {s[1]:.3f}] m (ddalpha = 0 feasible)")
  for w in walks:
    env, color = (polygon.lower, _MIN_COLOR) if w.bound == "min" else (polygon.upper, _MAX_COLOR)
    stop = w.alpha[-1]
    if w.bound == "min" and _status_name(result) == "C1":
      stop = min(stop, float(result.alpha_end))  # the engine's walk ends at the C1 point
    if stop > w.alpha[0] and not env.unbounded:
      xs, ys = env.segment(w.alpha[0], stop, 64)
      ax.plot(xs, clip(ys), color=color, lw=4, alpha=0.6, label=f"walk on ddalpha_{w.bound}")
      starts = w.piece_alpha[w.piece_alpha <= stop]
      ax.plot(starts, clip(env(starts)), "s", color=color, ms=5, mfc="white")
  if result is not None:
    ax.axvline(float(result.alpha_end), color="k", ls=":", lw=1,
               label=f"engine: alpha_end = {float(result.alpha_end):.3f} m ({_status_name(result)})")
  ax.axhline(0.0, color="k", lw=0.6)
  ax.axvline(0.0, color="k", lw=0.6)
  ax.set_xlim(xmin, xmax)
  ax.set_ylim(*ylim)
  ax.set_xlabel(ALPHA_LABEL)
  ax.set_ylabel(DDALPHA_LABEL)
  ax.set_title(title or "(alpha, ddalpha) polygon of feasible accelerations (Fig. 2)")
  ax.legend(loc="best", fontsize=7)
  return ax


def plot_phase(polygon: AlphaPolygon, walks: Sequence[Walk], result: Optional[Result] = None, *, ax=None,
               title: Optional[str] = None):
  """The trajectories the algorithm integrates, in the phase plane ``(alpha, dalpha)``.

  Each walk starts at ``(0, |com_vel|)``; squares mark where a new linear piece
  of its bound begins. ``S`` is shaded and the polygon's closed ends (C2 beyond)
  are dashed. With ``result``, the engine's end ``(alpha_end, dalpha_end)`` is
  starred (with its status and margin), and the min-walk is dashed past it
  (after a C1 the speed only grows).
  """
  ax = _axes(ax)
  s = polygon.static
  if np.all(np.isfinite(s)):
    ax.axvspan(s[0], s[1], color=_S_COLOR, alpha=0.15, label="static interval S")
  for end, closed in zip(polygon.feasible, polygon.closed):
    if closed:
      ax.axvline(end, color="k", ls="--", lw=1)
  if polygon.closed.any():
    ax.plot([], [], "k--", lw=1, label="end of the polygon (C2 beyond)")
  a_end = None if result is None else float(result.alpha_end)
  for w in walks:
    color = _MIN_COLOR if w.bound == "min" else _MAX_COLOR
    name = f"walk on ddalpha_{w.bound} (Alg. {1 if w.bound == 'min' else 2})"
    cut = w.alpha.size
    if w.bound == "min" and a_end is not None and _status_name(result) == "C1":
      cut = int(np.searchsorted(w.alpha, a_end + 1e-12))
      ax.plot(w.alpha[cut - 1:], w.dalpha[cut - 1:], color=color, ls="--", lw=1,
              label="past C1: no deceleration left")
    ax.plot(w.alpha[:cut], w.dalpha[:cut], color=color, lw=2, label=name)
    ax.plot(w.piece_alpha, w.piece_dalpha, "s", color=color, ms=5, mfc="white")
  if result is not None:
    ax.plot([a_end], [float(result.dalpha_end)], "*", color="tab:red", ms=14, mec="k", zorder=5,
            label=f"engine: {_status_name(result)}, margin {float(result.margin):+.3f}")
  ax.axhline(0.0, color="k", lw=0.6)
  xmin, xmax = _window(polygon, walks, result)
  ax.set_xlim(xmin, xmax)
  ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]))
  ax.set_xlabel(ALPHA_LABEL)
  ax.set_ylabel(DALPHA_LABEL)
  ax.set_title(title or "the trajectory the algorithm integrates (phase plane)")
  ax.legend(loc="best", fontsize=7)
  return ax


def plot_algorithm(com, com_vel, contacts: Contacts, gravity=_GRAVITY, *, result: Optional[Result] = None, axes=None,
                   n: int = 201, config: Config = Config(), title: Optional[str] = None):
  """One state's polygon (:func:`plot_alpha_polygon`) and walks (:func:`plot_phase`), side by side.

  Runs the engine on the state unless ``result`` is given, computes the polygon
  and the walks of Fig. 3's branch (the min-walk; the max-walk up to ``s_min``
  when the min-walk stopped before ``S``). The titles start with ``title`` (if
  given) and the engine's status. Returns the two Axes.
  """
  if axes is None:
    _, axes = plt.subplots(1, 2, figsize=(13, 4.6))
  if result is None:
    result = capturability(com, com_vel, contacts, None, gravity, config=config)
  poly = alpha_polygon(com, com_vel, contacts, gravity, n=n, config=config)
  walks = _walks_for(poly)
  name = f"{title} ({_status_name(result)})" if title else _status_name(result)
  plot_alpha_polygon(poly, walks, result, ax=axes[0], title=f"{name}: (alpha, ddalpha) polygon (Fig. 2)")
  plot_phase(poly, walks, result, ax=axes[1], title=f"{name}: the walk in (alpha, dalpha)")
  return axes


# ---------------------------------------------------------------------------
# The decision tree (Fig. 3).

# (key, text, parent, statuses that end here). Leaves take one row each, top to
# bottom in this order; a branch sits at the mean row of its children.
_TREE = (
    ("walk", "walk on ddalpha_min (Alg. 1)", None, ()),
    ("C1", "C1: ddalpha_min >= 0, gamma >= 0", "walk", (Status.C1,)),
    ("C2", "C2: no feasible ddalpha", "walk", (Status.C2,)),
    ("C3", "C3: dalpha = 0 (stopped)", "walk", ()),
    ("C3.1", "C3.1: stopped in S", "C3", (Status.C3_1,)),
    ("C3.2", "C3.2: stopped before S", "C3", ()),
    ("C3.2.1", "C3.2.1: ddalpha_max reaches S", "C3.2", (Status.C3_2_1,)),
    ("C3.2.2", "C3.2.2: ddalpha_max stops first", "C3.2", (Status.C3_2_2,)),
    ("C3.3", "C3.3: stopped beyond S", "C3", ()),
    ("C3.3+", "restart with -v stops in S", "C3.3", (Status.C3_3_CAPTURABLE,)),
    ("C3.3-", "restart with -v falls", "C3.3", (Status.C3_3_NOT_CAPTURABLE,)),
    ("C3.3?", "unsettled (max_reversals)", "C3.3", (Status.C3_3,)),
    ("noS", "S is empty", "C3", (Status.NO_STATIC_REGION,)),
    ("unb", "ddalpha_min = -inf: stops at once", "walk", (Status.UNBOUNDED_DECELERATION,)),
)
_OFF_TREE = (Status.ZERO_VELOCITY, Status.MAX_ITERATIONS, Status.INVALID_INPUT, Status.NO_CONTACT)
_CAPTURABLE = (Status.C3_1, Status.C3_2_1, Status.C3_3_CAPTURABLE, Status.UNBOUNDED_DECELERATION)
_UNKNOWN = (Status.C3_3, Status.MAX_ITERATIONS)


def decision_path(status) -> list:
  """The keys of :data:`_TREE`'s nodes from the root to the leaf of ``status`` (empty if off the tree)."""
  parent = {k: p for k, _, p, _ in _TREE}
  leaf = [k for k, _, _, ss in _TREE if int(status) in [int(s) for s in ss]]
  path = []
  node = leaf[0] if leaf else None
  while node is not None:
    path.append(node)
    node = parent[node]
  return path[::-1]


def _layout():
  """``key -> (column, row)`` of the tree's nodes."""
  children = {k: [c for c, _, p, _ in _TREE if p == k] for k, _, _, _ in _TREE}
  pos, leaves = {}, [0]

  def place(k, depth):
    if not children[k]:
      pos[k] = (depth, -leaves[0])
      leaves[0] += 1
    else:
      rows = [place(c, depth + 1) for c in children[k]]
      pos[k] = (depth, float(np.mean(rows)))
    return pos[k][1]

  place("walk", 0)
  return pos


def _leaf_color(statuses) -> str:
  if any(s in _CAPTURABLE for s in statuses):
    return "#b7e4b0"
  if any(s in _UNKNOWN for s in statuses):
    return "0.8"
  return "#f4b6b0" if statuses else "#cfe0f5"


def plot_decision(status, *, ax=None, title: Optional[str] = None):
  """The decision tree of Fig. 3 with the branch taken.

  Args:
    status: one :class:`capjax.Status` (its path is highlighted) or an array of
      them (a batch: every node gives how many states passed through it).

  Leaves are green where capturable, red where not, grey where unknown; nodes
  no state reached are faded. Statuses outside the tree (zero velocity,
  iteration caps, invalid input) are counted below it.
  """
  ax = _axes(ax, (13.0, 7.0))
  codes = np.asarray(status).reshape(-1).astype(int)
  single = np.ndim(status) == 0
  counts = {int(s): int(np.sum(codes == int(s))) for s in Status}
  children = {k: [c for c, _, p, _ in _TREE if p == k] for k, _, _, _ in _TREE}
  statuses = {k: ss for k, _, _, ss in _TREE}

  def total(k):
    return sum(counts[int(s)] for s in statuses[k]) + sum(total(c) for c in children[k])

  pos = _layout()
  on_path = set(decision_path(codes[0])) if single else {k for k in pos if total(k) > 0}
  boxes = {}
  for k, text, parent, ss in _TREE:
    label = text + (" <- this state" if single and ss and k in on_path else "")
    label += "" if single else f"\nn = {total(k)}"
    live = k in on_path
    boxes[k] = ax.text(*pos[k], label, ha="center", va="center", fontsize=8, alpha=1.0 if live else 0.4,
                       bbox=dict(boxstyle="round,pad=0.3", fc=_leaf_color(ss), ec="k" if live else "0.7",
                                 lw=1.5 if live else 0.6))
  for k, _, parent, _ in _TREE:
    if parent is not None:
      live = k in on_path
      # Anchored to the boxes themselves: from the parent's right edge to the child's left edge.
      ax.annotate("", xy=(0.0, 0.5), xycoords=boxes[k], xytext=(1.0, 0.5), textcoords=boxes[parent],
                  arrowprops=dict(arrowstyle="->", color="k" if live else "0.75", lw=2.0 if live else 0.8,
                                  shrinkA=4, shrinkB=4))
  off = ", ".join(s.name + ("" if single else f" {counts[int(s)]}") for s in _OFF_TREE)
  if single and int(codes[0]) in [int(s) for s in _OFF_TREE]:
    off = f"this state: {Status(int(codes[0])).name}"
  rows = [p[1] for p in pos.values()]
  ax.text(1.5, min(rows) - 1.1, "off the tree: " + off, ha="center", va="center", fontsize=8)
  ax.set_xlim(-0.55, 3.55)
  ax.set_ylim(min(rows) - 1.6, max(rows) + 0.7)
  ax.set_xticks(range(4), ["Algorithm 1:\nwalk", "how the walk\nended", "the stop\nvs. S", "Algorithm 2 /\nreversal"])
  ax.set_yticks([])
  for side in ("top", "right", "left"):
    ax.spines[side].set_visible(False)
  ax.set_xlabel("stage of the algorithm (Fig. 3)")
  ax.set_ylabel("branch (n: number of states)")
  if title is None:
    title = (f"decision tree (Fig. 3): this state ended in {Status(int(codes[0])).name}" if single
             else f"decision tree (Fig. 3): where {codes.size} states ended")
  ax.set_title(title)
  return ax


def plot_status_counts(status, *, ax=None, title: Optional[str] = None):
  """A bar per :class:`capjax.Status` present in ``status`` (any shape): how many states ended there."""
  ax = _axes(ax, (6.5, 4.0))
  codes = np.asarray(status).reshape(-1).astype(int)
  present = [s for s in Status if np.any(codes == int(s))]
  n = [int(np.sum(codes == int(s))) for s in present]
  colors = [_leaf_color((s,)) for s in present]
  y = np.arange(len(present))
  ax.barh(y, n, color=colors, edgecolor="k")
  for yi, ni in zip(y, n):
    ax.text(ni, yi, f" {ni} ({100 * ni / codes.size:.1f}%)", va="center", fontsize=8)
  ax.set_yticks(y, [s.name for s in present])
  ax.invert_yaxis()
  ax.set_xlim(0, 1.25 * max(n + [1]))
  ax.set_xlabel("states [count]")
  ax.set_ylabel("Result.status [Fig. 3 branch]")
  ax.set_title(title or f"statuses of {codes.size} states (green: capturable, red: not)")
  return ax


# ---------------------------------------------------------------------------
# Series: rollouts, pushes, contact placement.


def plot_over_time(time, values, fell=None, *, ylabel: str, ax=None, title: Optional[str] = None,
                   symlog: Optional[float] = None, fall_time=None):
  """One line per rollout of ``values (n, T)`` over ``time (T,)`` [s], red where it fell, blue where not.

  Args:
    ylabel: the quantity and its unit (required: every axis says its unit).
    symlog: a symmetric-log y axis, linear within ``+-symlog``.
    fall_time: ``(n,)`` [s]; the fall is crossed on each fallen line.
  """
  ax = _axes(ax, (6.5, 4.0))
  t, y = _np(time), _np(values)
  fell = np.zeros(y.shape[0], bool) if fell is None else _np(fell).astype(bool)
  for i in range(y.shape[0]):
    ax.plot(t, y[i], color="tab:red" if fell[i] else _MIN_COLOR, lw=0.9, alpha=0.8)
    if fell[i] and fall_time is not None and np.isfinite(fall_time[i]):
      k = min(int(np.searchsorted(t, fall_time[i] - 1e-9)), len(t) - 1)
      ax.plot(t[k], y[i, k], "kx", ms=6)
  ax.plot([], [], color="tab:red", label=f"fell ({int(fell.sum())})")
  ax.plot([], [], color=_MIN_COLOR, label=f"did not fall ({int((~fell).sum())})")
  if symlog:
    ax.set_yscale("symlog", linthresh=symlog)
  ax.set_xlabel("time after the push [s]")
  ax.set_ylabel(ylabel)
  ax.set_title(title or f"{ylabel.split(' [')[0]} over time, {y.shape[0]} rollouts")
  ax.legend(loc="best", fontsize=8)
  return ax


def plot_margin_along(s, margin, status=None, *, s_star=None, ax=None, title: Optional[str] = None,
                      xlabel: str = "push size s along d [m/s]"):
  """The margin of ``com_vel + s d`` against ``s`` (a push study), coloured by status.

  Args:
    s: ``(m,)`` push sizes [m/s]; margin: ``(m,)`` the engine's margins there.
    status: ``(m,)`` their :class:`capjax.Status` codes (one colour each).
    s_star: the largest capturable push found (e.g. :func:`capjax.studies.max_push`), drawn as a line.
  """
  ax = _axes(ax, (6.5, 4.0))
  s, m = _np(s), _np(margin)
  codes = np.zeros(s.shape, int) if status is None else _np(status).astype(int)
  for c in np.unique(codes):
    sel = codes == c
    ax.plot(s[sel], m[sel], ".", ms=4, label=Status(int(c)).name if status is not None else "margin")
  if s_star is not None:
    ax.axvline(float(s_star), color="k", ls="--", lw=1, label=f"largest capturable push {float(s_star):.4f} m/s")
  ax.axhline(0.0, color="k", lw=0.6)
  ax.set_xlabel(xlabel)
  ax.set_ylabel(MARGIN_LABEL)
  ax.set_title(title or "capturability margin along a push")
  ax.legend(loc="best", fontsize=8)
  return ax


def plot_contact_search(grid, result=None, *, ax=None, title: Optional[str] = None,
                        value_label: str = "objective: mean clipped margin"):
  """The contact-placement objective on a grid (:func:`capjax.studies.grid_search_contact`) and an optimizer's path.

  Args:
    grid: a :class:`capjax.studies.GridResult`.
    result: a :class:`capjax.studies.ContactResult` (its iterates are drawn).
  """
  ax = _axes(ax, (6.5, 5.0))
  xs, zs, values = _np(grid.xs), _np(grid.zs), _np(grid.values)
  im = ax.pcolormesh(xs, zs, values, shading="nearest", cmap="viridis")
  ax.figure.colorbar(im, ax=ax, label=value_label + " [m/s^2 or m/s]")
  gp = _np(grid.p)
  ax.plot(*gp, "x", color="orange", ms=11, mew=2, label=f"grid best: {float(grid.value):.3f}")
  if result is not None:
    hp = _np(result.history_p)
    ax.plot(hp[:, 0], hp[:, 1], "w.-", lw=1, ms=3, label="optax iterates")
    ax.plot(*hp[0], "wo", ms=7, label=f"start: {float(result.value0):.3f}")
    ax.plot(*_np(result.p), "r*", ms=14, label=f"optax best: {float(result.value):.3f}")
  ax.set_xlabel("hand position along the wall [m]")
  ax.set_ylabel("hand height [m]")
  ax.set_title(title or "where to put the hand: objective and the optimizer's path")
  ax.legend(loc="lower right", fontsize=8)
  return ax


# ---------------------------------------------------------------------------
# A MuJoCo scene without a renderer.


def _box_edges(center, rot, half):
  """The 12 edges ``(12, 2, 3)`` of a box [m]."""
  s = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
  corners = center + (s * half) @ rot.T
  pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if np.sum(s[a] != s[b]) == 1]
  return np.array([[corners[a], corners[b]] for a, b in pairs])


def plot_mujoco_scene(model, data, *, contacts: Optional[Contacts] = None, ax=None, title: Optional[str] = None,
                      floor_half: float = 1.0):
  """A stick drawing of a MuJoCo scene from its geoms: where no offscreen renderer is available.

  Capsules and cylinders are segments, spheres and ellipsoids points, boxes
  wireframes; a plane is drawn as a square of half size ``floor_half`` [m]
  where its size is 0 (infinite). Robot geoms (those of the tree with the first
  free joint) are blue, the environment grey; ``contacts`` (e.g. from
  :func:`capjax.mjx.centroidal_state`) are red.

  Args:
    model: ``mujoco.MjModel``; data: ``mujoco.MjData`` after ``mj_forward``.
  """
  import mujoco  # only here: capjax.plot does not need MuJoCo otherwise

  from capjax.mjx.bridge import robot_geoms

  ax = _axes(ax, (6.0, 6.0), "3d")
  robot = robot_geoms(model)
  gt = mujoco.mjtGeom
  pts = []
  for g in range(model.ngeom):
    kind, size = int(model.geom_type[g]), np.asarray(model.geom_size[g])
    c, rot = np.asarray(data.geom_xpos[g]), np.asarray(data.geom_xmat[g]).reshape(3, 3)
    color = _MIN_COLOR if robot[g] else "0.55"
    if kind in (gt.mjGEOM_CAPSULE, gt.mjGEOM_CYLINDER):
      ends = np.stack([c - size[1] * rot[:, 2], c + size[1] * rot[:, 2]])
      ax.plot(*ends.T, color=color, lw=max(1.0, 60 * size[0]), solid_capstyle="round")
      pts.append(ends)
    elif kind == gt.mjGEOM_BOX:
      for e in _box_edges(c, rot, size):
        ax.plot(*e.T, color=color, lw=0.8)
      pts.append(c[None])
    elif kind == gt.mjGEOM_PLANE:
      half = np.where(size[:2] > 0, size[:2], floor_half)
      for e in _box_edges(c, rot, np.array([half[0], half[1], 0.0]))[::2]:
        ax.plot(*e.T, color=color, lw=0.6, alpha=0.6)
    else:
      ax.scatter(*c, color=color, s=max(4.0, 4000 * size[0] ** 2))
      pts.append(c[None])
  if contacts is not None:
    p = _np(contacts.points)[_np(contacts.mask).astype(bool)]
    ax.scatter(*p.T, color="tab:red", s=20, label=f"{len(p)} contact points")
    ax.legend(loc="upper left", fontsize=8)
  robot_pts = np.asarray(data.xipos)[np.asarray(model.body_rootid) != 0] if model.nbody > 1 else np.zeros((0, 3))
  _equal_3d(ax, np.concatenate(pts + [robot_pts]) if pts else robot_pts)
  ax.set_xlabel("x [m]")
  ax.set_ylabel("y [m]")
  ax.set_zlabel("z [m]")
  ax.set_title(title or "the scene's geoms (blue: robot, grey: environment)")
  return ax


def close(ax_or_fig=None) -> None:
  """Closes the figure of ``ax_or_fig`` (an Axes, an array of them or a Figure), or all figures."""
  if ax_or_fig is None:
    plt.close("all")
    return
  first = np.asarray(ax_or_fig, dtype=object).reshape(-1)[0]
  plt.close(first.figure if hasattr(first, "figure") else first)
