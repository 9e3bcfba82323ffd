"""Independent float64 reference ("oracle") for zero-step capturability.

Del Prete, Tonneau & Mansard, "Zero Step Capturability for Legged Robots in
Multi Contact", IEEE T-RO 2018 (Sections II-III, Algorithms 1-3, Appendices
A-C).  Everything here is plain numpy + ``scipy.optimize.linprog(method="highs")``
and shares no code with the JAX engine in ``capjax``: it is meant to be slow,
simple to audit and robust, and to be what one writes "without capjax".

Units and conventions
---------------------
* Positions in m, velocities in m/s, accelerations in m/s^2, times in s.
* Point-mass model with constant angular momentum (dl/dt = 0).  Every LP is
  written *per unit mass* (forces divided by m), so no result depends on the
  mass; ``mass`` is accepted only to check it is positive (and to scale the
  optional flywheel's bound, ``angular_momentum_rate_max``, beyond the paper).
* Everything is expressed relative to the initial CoM ``c0`` (lever arms
  ``r_i = p_i - c0``), so results do not depend on the world origin.
* CoM on the line ``c(t) = c0 + alpha(t) v`` with ``v = com_vel/||com_vel||``
  and ``dalpha(0) = ||com_vel||``.
* Friction cones: 4-generator pyramids, see :func:`reference_generators`.
  With ``w_ik = [u_ik ; r_i x u_ik]`` (6-vectors, the columns of ``W``) the
  contact-stability condition at ``(alpha, ddalpha)`` is (paper eq. 25 / 9)::

      exists lambda >= 0 :  W lambda = [v ddalpha - g ; alpha (g x v)]
                                     = e ddalpha + b0 + b1 alpha,
      e = [v; 0],  b0 = [-g; 0],  b1 = [0; g x v].

  (From sum f = ddc - g and sum (p_i - c) x f_i = 0 with c = c0 + alpha v:
  sum r_i x f_i = alpha v x (ddalpha v - g) = alpha (g x v).)

Piecewise-linear acceleration bounds
------------------------------------
``ddalpha_min(alpha) = F(alpha)`` with ``F(alpha) = min z s.t. W lambda - e z =
b0 + b1 alpha``; ``ddalpha_max(alpha) = -F'(alpha)`` with ``F'`` the same LP
with ``+e z``.  Both ``F`` are convex piecewise-linear (LP dual:
``F(alpha) = max_{y in D} (b0 + b1 alpha).y``, a max of affine functions).
A piece starting at the current alpha is found with three LPs, none of which
relies on simplex-basis bookkeeping:

1. value:  ``F(alpha)`` (primal LP);
2. slope:  the right derivative.  For a max of affine functions it is
   ``max b1.y`` over the optimal dual face (Danskin); we solve the dual LP
   ``max b1.y  s.t. W^T y <= 0, -s e.y = 1, (b0 + b1 alpha).y >= F - eps``.
   The relaxation ``eps`` (1e-12 of the acceleration scale, enlarged only if
   HiGHS fails) only lets the acceleration used along the piece exceed the
   true bound by at most eps (proof in :meth:`_Problem.slope`);
3. extent: the largest ``h >= 0`` such that ``F(alpha + h) <= F + gamma h``
   (+ the same tiny band), one LP, +inf when unbounded.  Because the line
   supports the convex F from below on the right, this is exactly the
   linear piece (or up to the right end of the feasible interval).

The decision tree (C1, C2, C3.x) then follows Algorithms 1 and 2; the
pieces are integrated in closed form (:func:`_integrate_piece`).

Tolerances (all documented where used)
--------------------------------------
* length scale ``L = max(1 m, max_i ||p_i - c0||)``; acceleration scale
  ``G = max(1 m/s^2, ||g||)``;
* membership of alpha in the static region S: ``|alpha - S| <= 1e-9 * L``;
* the end of a piece is snapped onto the right end of the feasible interval
  when within ``1e-9 * L`` (-> C2);
* slope relaxation / extent band: ``1e-12 * max(G, |F|)`` (then 1e-10, 1e-8
  if HiGHS fails, which has not been observed);
* HiGHS runs with primal/dual feasibility tolerances 1e-10; an "infeasible"
  verdict is confirmed with HiGHS' default tolerances (1e-7), so feasibility
  decisions (static equilibrium, C2 at the start, empty S) accept points
  within about 1e-7 (scaled) of the polygon;
* a piece shorter than ``1e-13 * L`` is treated as a numerical sliver and
  replaced by a secant step of ``1e-7 * L`` (convexity makes the chord
  feasible); this fallback has not been needed on any state tried.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

__all__ = [
    "ReferenceResult",
    "reference_generators",
    "reference_static_equilibrium",
    "reference_capturability",
    "integrate_lds",
    "STATUSES",
]

STATUSES = (
    "C1",
    "C2",
    "C3.1",
    "C3.2.1",
    "C3.2.2",
    "C3.3",
    "UNBOUNDED_DECELERATION",
    "ZERO_VELOCITY",
    "NO_STATIC_REGION",
)

# HiGHS options: tighter feasibility tolerances than the 1e-7 defaults, so the
# vertices found (piece ends, S bounds) are accurate to ~1e-10; the LPs are
# tiny and well scaled (unit generators, lever arms of order 1 m, g ~ 10).
_HIGHS_OPTIONS = {
    "primal_feasibility_tolerance": 1e-10,
    "dual_feasibility_tolerance": 1e-10,
}

_MAX_PIECES = 500          # hard cap on the number of pieces of one walk
_S_TOL_REL = 1e-9          # membership in S, relative to L
_SNAP_TOL_REL = 1e-9       # snapping a piece end onto the feasible right end
_SLIVER_REL = 1e-13        # "no progress" threshold, relative to L
_SECANT_REL = 1e-7         # secant step used when no progress is made
_BAND_RELS = (1e-12, 1e-10, 1e-8)  # slope-face relaxation / extent band, relative to G
_GAMMA_ZERO = 1e-200       # |gamma| below this: exact gamma == 0 formulas


# Counts of numerical fallbacks taken (debugging aid only; never affects results).
_DIAGNOSTICS: Counter = Counter()


# ---------------------------------------------------------------------------
# Result type
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ReferenceResult:
    """Outcome of :func:`reference_capturability` for one state.

    Attributes
    ----------
    status : str
        One of :data:`STATUSES` (decision tree of the paper's Fig. 3, plus
        "UNBOUNDED_DECELERATION" (velocity points into the support: the LP for
        ddalpha_min is unbounded and the CoM stops instantly inside S),
        "ZERO_VELOCITY" (||com_vel|| <= zero_velocity_tol: plain static
        equilibrium test) and "NO_STATIC_REGION" (the CoM stops but no alpha
        on its line allows static equilibrium)).
    capturable : bool
        True for C3.1, C3.2.1, UNBOUNDED_DECELERATION and a statically
        balanced ZERO_VELOCITY state.  C3.3 (not handled by the paper) gives
        False.
    margin : float
        Not capturable: ``-dalpha`` at termination (m/s, <= 0).  Capturable:
        ``-ddalpha_min`` at the stop (m/s^2, >= 0, +inf when unbounded).
        0 for C3.3, C3.2.2, NO_STATIC_REGION and ZERO_VELOCITY.
    alpha_end, dalpha_end : float
        1-D state (m, m/s) where the algorithm ended (for C3.2.1: s_min, 0).
    stop_time : float
        Time (s) of the integrated trajectory that produced (alpha_end,
        dalpha_end): the ddalpha_min walk, or the ddalpha_max walk for C3.2.x.
    final_com, final_com_vel : (3,) arrays
        ``com + alpha_end v`` and ``dalpha_end v`` (world frame).
    s_min, s_max : float
        Static region S = [s_min, s_max] along the line (may be +-inf); NaN
        if not computed or S is empty.
    n_pieces : int
        Number of linear pieces integrated (both walks together).
    n_lps : int
        Number of LPs solved (linprog calls, retries included).
    """

    status: str
    capturable: bool
    margin: float
    alpha_end: float
    dalpha_end: float
    stop_time: float
    final_com: np.ndarray = field(repr=False)
    final_com_vel: np.ndarray = field(repr=False)
    s_min: float = math.nan
    s_max: float = math.nan
    n_pieces: int = 0
    n_lps: int = 0


# ---------------------------------------------------------------------------
# Friction cones
# ---------------------------------------------------------------------------
def reference_generators(normals, mu, tangents=None) -> np.ndarray:
    """Unit generators of the linearised (4-sided pyramid) friction cones.

    Parameters
    ----------
    normals : (K, 3) array
        Contact normals (any length > 0; normalised here).
    mu : float or (K,) array
        Friction coefficients.
    tangents : (K, 3) array or None
        Optional first tangent directions.  They are projected orthogonally
        to the normal and normalised.  Without them (authors' code):
        ``t1 = n x (0, 1, 0)``, or ``n x (1, 0, 0)`` when
        ``||n x (0, 1, 0)|| < 1e-6``, normalised.

    Returns
    -------
    (K, 4, 3) array
        ``u_k = n + s1 (mu/sqrt 2) t1 + s2 (mu/sqrt 2) t2`` with ``t2 = n x t1``
        and (s1, s2) in the order (+,+), (+,-), (-,+), (-,-); each normalised to
        unit length.  Contact force = sum_k lambda_k u_k, lambda >= 0.
    """
    n = np.atleast_2d(np.asarray(normals, dtype=np.float64))
    K = n.shape[0]
    nn = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(nn <= 0.0):
        raise ValueError("contact normals must be non-zero")
    n = n / nn
    mu = np.broadcast_to(np.asarray(mu, dtype=np.float64), (K,))
    if tangents is not None:
        t = np.atleast_2d(np.asarray(tangents, dtype=np.float64))
        t1 = t - np.sum(t * n, axis=1, keepdims=True) * n
    else:
        t1 = np.cross(n, np.array([0.0, 1.0, 0.0]))
        small = np.linalg.norm(t1, axis=1) < 1e-6
        if np.any(small):
            t1[small] = np.cross(n[small], np.array([1.0, 0.0, 0.0]))
    tn = np.linalg.norm(t1, axis=1, keepdims=True)
    if np.any(tn <= 0.0):
        raise ValueError("tangent parallel to the normal")
    t1 = t1 / tn
    t2 = np.cross(n, t1)
    k = (mu / math.sqrt(2.0))[:, None]
    u = np.stack(
        [n + k * t1 + k * t2, n + k * t1 - k * t2, n - k * t1 + k * t2, n - k * t1 - k * t2],
        axis=1,
    )
    return u / np.linalg.norm(u, axis=2, keepdims=True)


# ---------------------------------------------------------------------------
# LP helper
# ---------------------------------------------------------------------------
_OPT, _INFEASIBLE, _UNBOUNDED = "optimal", "infeasible", "unbounded"


class _LPCounter:
    def __init__(self):
        self.n = 0


def _solve(counter, c, A_eq, b_eq, bounds, A_ub=None, b_ub=None):
    """linprog(method="highs") returning (kind, x, fun).

    First solved with tight tolerances (:data:`_HIGHS_OPTIONS`).  An
    "infeasible" answer is confirmed with HiGHS' default tolerances (1e-7):
    a point within 1e-7 of the polygon must not end a walk spuriously (only
    walk-ending LPs are infeasible, so this is cheap).  HiGHS' presolve may
    answer "infeasible or unbounded" (scipy status 4) or report numerical
    trouble; then the LP is re-solved without presolve, and if still
    ambiguous the feasibility question is settled by a zero-objective LP
    (feasible -> unbounded, else infeasible).
    """
    def run(cost, tight=True, presolve=True):
        counter.n += 1
        opts = dict(_HIGHS_OPTIONS if tight else {}, presolve=presolve)
        return linprog(cost, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq,
                       bounds=bounds, method="highs", options=opts)

    res = run(c)
    if res.status == 2:
        res2 = run(c, tight=False)
        if res2.status in (0, 3):
            _DIAGNOSTICS["infeasible_not_confirmed"] += 1
            res = res2
    if res.status not in (0, 2, 3):
        _DIAGNOSTICS["highs_retry"] += 1
        res = run(c, presolve=False)
        if res.status not in (0, 2, 3):
            res = run(c, tight=False, presolve=False)
    if res.status == 0:
        return _OPT, res.x, float(res.fun)
    if res.status == 2:
        return _INFEASIBLE, None, math.nan
    if res.status == 3:
        return _UNBOUNDED, None, -math.inf
    feas = run(np.zeros_like(c), tight=False, presolve=False)
    if feas.status == 0:
        return _UNBOUNDED, None, -math.inf
    if feas.status == 2:
        return _INFEASIBLE, None, math.nan
    raise RuntimeError(f"HiGHS failed: status {res.status}: {res.message}")


# ---------------------------------------------------------------------------
# The parametrised LP family for one state
# ---------------------------------------------------------------------------
class _Problem:
    """The (alpha, ddalpha) polygon of one state, accessed through LPs.

    ``sense = +1`` addresses ddalpha_min (z = ddalpha), ``sense = -1``
    addresses ddalpha_max (z = -ddalpha); in both cases the LP is
    ``F(alpha) = min z  s.t.  W lambda - sense e z = b0 + b1 alpha``, convex.
    """

    def __init__(self, com, com_vel_dir, points, normals, mu, gravity, tangents, mask, counter, rate_max=0.0):
        com = np.asarray(com, dtype=np.float64).reshape(3)
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        normals = np.atleast_2d(np.asarray(normals, dtype=np.float64))
        K = points.shape[0]
        mu = np.broadcast_to(np.asarray(mu, dtype=np.float64), (K,))
        if tangents is not None:
            tangents = np.atleast_2d(np.asarray(tangents, dtype=np.float64))
        if mask is not None:
            keep = np.asarray(mask, dtype=bool).reshape(K)
            points, normals, mu = points[keep], normals[keep], mu[keep]
            if tangents is not None:
                tangents = tangents[keep]
        g = np.asarray(gravity, dtype=np.float64).reshape(3)
        r = points - com                       # lever arms relative to c0
        if r.shape[0] > 0:
            u = reference_generators(normals, mu, tangents)        # (K,4,3)
            top = u.reshape(-1, 3)
            bot = np.cross(np.repeat(r, 4, axis=0), top)
            self.W = np.vstack([top.T, bot.T])                       # (6, 4K)
            self.L = max(1.0, float(np.max(np.linalg.norm(r, axis=1))))
        else:
            # No active contact: a single zero column keeps the LPs well formed
            # and changes nothing (zero force).
            self.W = np.zeros((6, 1))
            self.L = 1.0
        # The flywheel (beyond the paper): a rate of angular momentum tau per
        # unit mass, |tau_i| <= rate_max, joins the moment rows as 3 bounded
        # variables after the forces; LPs of static equilibrium fix it at 0.
        self.rate_max = float(rate_max)
        self.n_force = self.W.shape[1]
        if self.rate_max > 0:
            self.W = np.hstack([self.W, np.vstack([np.zeros((3, 3)), np.eye(3)])])
        self.M = self.W.shape[1]
        v = np.zeros(3) if com_vel_dir is None else np.asarray(com_vel_dir, dtype=np.float64)
        self.e = np.concatenate([v, np.zeros(3)])
        self.b0 = np.concatenate([-g, np.zeros(3)])
        self.b1 = np.concatenate([np.zeros(3), np.cross(g, v)])
        self.G = max(1.0, float(np.linalg.norm(g)))
        self.counter = counter
        self._right_end = None

    # -- bounds helpers ----------------------------------------------------
    def _lam_bounds(self, static=False):
        tau = 0.0 if static else self.rate_max
        return [(0.0, None)] * self.n_force + [(-tau, tau)] * (self.M - self.n_force)

    # -- static equilibrium at c0 + alpha v (ddalpha = 0) -----------------
    def static_feasible(self, alpha=0.0) -> bool:
        kind, _, _ = _solve(self.counter, np.zeros(self.M), self.W,
                            self.b0 + self.b1 * alpha, self._lam_bounds(static=True))
        return kind != _INFEASIBLE

    def static_region(self):
        """S = [s_min, s_max] (Appendix A): extreme alphas with ddalpha = 0
        feasible.  Returns (s_min, s_max), +-inf when unbounded, or None
        when S is empty."""
        A = np.hstack([-self.b1[:, None], self.W])
        bounds = [(None, None)] + self._lam_bounds(static=True)
        c = np.zeros(self.M + 1)
        c[0] = 1.0
        kind, x, _ = _solve(self.counter, c, A, self.b0, bounds)
        if kind == _INFEASIBLE:
            return None
        s_min = -math.inf if kind == _UNBOUNDED else float(x[0])
        kind, x, _ = _solve(self.counter, -c, A, self.b0, bounds)
        if kind == _INFEASIBLE:      # cannot happen after a feasible min; be safe
            return None
        s_max = math.inf if kind == _UNBOUNDED else float(x[0])
        return s_min, s_max

    def right_end(self) -> float:
        """Largest alpha for which some ddalpha is feasible (the right end of
        the feasible interval of the polygon; +inf if unbounded).  Cached."""
        if self._right_end is None:
            A = np.hstack([-self.b1[:, None], -self.e[:, None], self.W])
            bounds = [(None, None), (None, None)] + self._lam_bounds()
            c = np.zeros(self.M + 2)
            c[0] = -1.0
            kind, x, _ = _solve(self.counter, c, A, self.b0, bounds)
            if kind == _OPT:
                self._right_end = float(x[0])
            elif kind == _UNBOUNDED:
                self._right_end = math.inf
            else:
                self._right_end = -math.inf
        return self._right_end

    # -- the three LPs that give one piece ---------------------------------
    def value(self, alpha, sense):
        """(kind, F(alpha)) for the LP of the given sense."""
        A = np.hstack([-sense * self.e[:, None], self.W])
        c = np.zeros(self.M + 1)
        c[0] = 1.0
        bounds = [(None, None)] + self._lam_bounds()
        kind, x, _ = _solve(self.counter, c, A, self.b0 + self.b1 * alpha, bounds)
        return kind, (float(x[0]) if kind == _OPT else (-math.inf if kind == _UNBOUNDED else math.nan))

    def slope(self, alpha, F, sense):
        """Right derivative of F at alpha (may be +inf at the right end).

        Dual of the value LP: F(alpha) = max (b0 + b1 alpha).y over
        D = {y : W^T y <= 0, -sense e.y = 1}.  By Danskin's theorem the right
        derivative of this max of affine functions is max b1.y over the
        optimal face.  The face is relaxed to objective >= F - eps.  If y'
        is returned with (b0 + b1 alpha).y' = F - delta, delta <= eps, the
        line F + (b1.y')(alpha' - alpha) is above the dual minorant
        (b0 + b1 alpha').y' <= F(alpha') by exactly delta, hence never more
        than eps above the true F: the error made is at most eps in
        acceleration (and the line is still feasible since it is >= F on the
        part used, see :meth:`extent`).
        """
        scale = max(self.G, abs(F))
        rhs = self.b0 + self.b1 * alpha
        # With the flywheel the dual objective is (b0 + b1 alpha).y - rate_max ||y_moment||_1:
        # variables [y (6), s (3)] with s >= |y[3:6]|.
        nf, fw = self.n_force, self.rate_max > 0
        ns = 3 if fw else 0
        Wf = self.W[:, :nf]
        A_ub = np.vstack([np.hstack([Wf.T, np.zeros((nf, ns))]),
                          np.concatenate([-rhs, self.rate_max * np.ones(ns)])[None, :]])
        if fw:
            E = np.hstack([np.zeros((3, 3)), np.eye(3)])
            A_ub = np.vstack([A_ub, np.hstack([E, -np.eye(3)]), np.hstack([-E, -np.eye(3)])])
        A_eq = np.concatenate([-sense * self.e, np.zeros(ns)])[None, :]
        cost = np.concatenate([-self.b1, np.zeros(ns)])
        for eps_rel in _BAND_RELS:
            # The error in the slope is about eps / (distance to the next
            # breakpoint), so eps is kept tiny; it is enlarged only when HiGHS
            # cannot find the (nearly degenerate) relaxed face.
            b_ub = np.concatenate([np.zeros(nf), [-(F - eps_rel * scale)], np.zeros(2 * ns)])
            kind, y, _ = _solve(self.counter, cost, A_eq, np.array([1.0]),
                                [(None, None)] * 6 + [(0.0, None)] * ns, A_ub=A_ub, b_ub=b_ub)
            if kind == _OPT:
                return float(self.b1 @ y[:6])
            if kind == _UNBOUNDED:
                return math.inf
            _DIAGNOSTICS["slope_retry"] += 1
        return math.nan                         # numerical trouble: caller falls back

    def extent(self, alpha, F, gF, sense):
        """Largest h >= 0 such that F(alpha + h) <= F + gF h + tol.

        LP: max h  s.t.  W lambda - sense e z - b1 h = b0 + b1 alpha,
        z - gF h <= F + tol, h >= 0, lambda >= 0, z free.
        (A feasible z is >= F(alpha + h), so this says the polygon reaches
        below the line.)  For the exact right derivative the line supports the
        convex F from below, so the feasible h form exactly the linear piece
        starting at alpha (up to the right end of the feasible interval).
        The band ``tol`` (1e-12 max(G, |F|), enlarged to 1e-10 then 1e-8 only
        if no progress is made) keeps h = 0 feasible when F or gF carry
        round-off, so an error in the slope costs at most ``tol`` in
        acceleration instead of a spurious "no progress"; a slope slightly too
        large (see :meth:`slope`) makes the piece end where F crosses the
        line, at most eps above F.
        Returns +inf when unbounded, nan on numerical trouble.
        """
        scale = max(self.G, abs(F))
        A_eq = np.hstack([-self.b1[:, None], -sense * self.e[:, None], self.W])
        b_eq = self.b0 + self.b1 * alpha
        A_ub = np.zeros((1, self.M + 2))
        A_ub[0, 0], A_ub[0, 1] = -gF, 1.0
        c = np.zeros(self.M + 2)
        c[0] = -1.0
        bounds = [(0.0, None), (None, None)] + self._lam_bounds()
        h = math.nan
        for tol_rel in _BAND_RELS:
            b_ub = np.array([F + tol_rel * scale])
            kind, x, _ = _solve(self.counter, c, A_eq, b_eq, bounds, A_ub=A_ub, b_ub=b_ub)
            if kind == _UNBOUNDED:
                return math.inf
            if kind == _OPT:
                h = max(0.0, float(x[0]))
                if h > _SLIVER_REL * self.L:
                    return h
            # No progress (or trouble): genuine only at the right end of the
            # feasible interval; otherwise round-off put the line just below F.
            _DIAGNOSTICS["extent_retry"] += 1
        return h


# ---------------------------------------------------------------------------
# Closed-form integration of one linear piece (Appendix B, Algorithm 3)
# ---------------------------------------------------------------------------
def _integrate_piece(d, a, gamma, L):
    """Integrate ddx = a + gamma x from x = 0, dx = d > 0, up to x = L.

    Shifted coordinates: x = alpha - alpha0, a = beta + gamma alpha0 is the
    acceleration at the start of the piece.  Stops at the first of
    dx = 0 (C3 event) or x = L (end of the piece; L may be +inf).

    Returns ``(stopped, x_end, dx_end, dt)``.

    These are the paper's closed-form solutions (18)-(24) rearranged so that
    no quantity beta/gamma appears (it blows up for small |gamma|) and no
    difference of large cosh/sinh terms is formed:

    * energy: dx^2 = d^2 + 2 a x + gamma x^2 along the piece (first integral
      of (17), equivalent to (18)); the stop position is its smallest
      positive root, written in a cancellation-free form; it reduces to
      (23), x_zv = -d^2/(2a), at gamma = 0;
    * stop time (19): gamma > 0: atanh(d w / (-a)) / w, w = sqrt(gamma)
      (as log((d w - a)/sqrt(a^2 - gamma d^2)) / w when the argument is large);
      gamma < 0: atan2(d w, -a) / w, w = sqrt(-gamma) (the real form of
      (19); atan2 picks the branch in (0, pi/w) also when a > 0);
      gamma = 0: -d / a;
    * time to reach L (20)-(21), (24): gamma > 0 with p = dx + w u and
      q = dx - w u (u = x + a/gamma), p(t) = p0 e^{wt}, q(t) = q0 e^{-wt},
      written with log1p; gamma < 0 with the phase of dx + i w u, which
      rotates at rate w; gamma = 0: 2L / (d + dx_end).
    """
    if not d > 0.0:
        raise ValueError("d must be > 0")
    if abs(gamma) < _GAMMA_ZERO:
        gamma = 0.0
    # --- stop position (inf if dx never vanishes) ---
    disc = a * a - gamma * d * d
    if gamma == 0.0:
        x_zv = d * d / (-2.0 * a) if a < 0.0 else math.inf
    elif gamma < 0.0:
        s = math.sqrt(disc)
        x_zv = d * d / (s - a) if a <= 0.0 else (a + s) / (-gamma)
    else:
        x_zv = d * d / (math.sqrt(disc) - a) if (a < 0.0 and disc > 0.0) else math.inf

    v2 = d * d + L * (2.0 * a + gamma * L) if math.isfinite(L) else math.inf
    if x_zv <= L or v2 <= 0.0:
        # (v2 <= 0 with x_zv > L only by round-off: the stop is at L itself;
        # never hand a zero speed to the next piece.)
        x_zv = min(x_zv, L)
        if gamma == 0.0:
            t = d / (-a)
        elif gamma > 0.0:
            w = math.sqrt(gamma)
            x = d * w / (-a)
            # atanh(x) = log((-a + d w) / sqrt(disc)): the log form stays
            # finite when x rounds to 1 (disc tiny); atanh is more accurate
            # for small x (small gamma).
            t = (math.atanh(x) if x < 0.5 else math.log((d * w - a) / math.sqrt(disc))) / w
        else:
            w = math.sqrt(-gamma)
            t = math.atan2(d * w, -a) / w
        return True, x_zv, 0.0, t

    if not math.isfinite(L):
        raise ArithmeticError("piece neither stops nor ends")
    v1 = math.sqrt(max(v2, 0.0))
    dv = L * (2.0 * a + gamma * L) / (v1 + d)          # v1 - d without cancellation
    if gamma == 0.0:
        t = 2.0 * L / (d + v1)
    elif gamma > 0.0:
        w = math.sqrt(gamma)
        if a >= 0.0:
            t = math.log1p(w * (dv + w * L) / (a + d * w)) / w
        else:
            t = -math.log1p(w * (dv - w * L) / (d * w - a)) / w
    else:
        w = math.sqrt(-gamma)
        re = w * w * (v1 * d - a * L) + a * a
        im = w * (a * dv + d * w * w * L)
        t = max(0.0, math.atan2(im, re)) / w
    return False, L, v1, t


def integrate_lds(alpha0, dalpha0, beta, gamma, alpha_bar):
    """Integrate ddalpha = beta + gamma alpha from (alpha0, dalpha0 > 0) until
    dalpha = 0 or alpha = alpha_bar (Algorithm 3 of the paper).

    Returns ``(alpha_end, dalpha_end, dt, stopped)``.  See
    :func:`_integrate_piece` for the closed forms used.
    """
    stopped, x, dx, t = _integrate_piece(float(dalpha0), float(beta + gamma * alpha0),
                                         float(gamma), float(alpha_bar - alpha0))
    return (alpha0 + x if stopped else float(alpha_bar)), dx, t, stopped


# ---------------------------------------------------------------------------
# Walks along the piecewise-linear bounds (Algorithms 1 and 2)
# ---------------------------------------------------------------------------
@dataclass
class _WalkEnd:
    kind: str           # "stopped", "C1", "C2", "unbounded", "target"
    alpha: float
    dalpha: float
    time: float
    pieces: int
    acc: float = math.nan   # ddalpha of the walk's bound at alpha (when known)


def _walk(prob: _Problem, sense: int, d0: float, target: float | None = None) -> _WalkEnd:
    """Integrate ddalpha = ddalpha_min (sense=+1, Alg. 1) or ddalpha_max
    (sense=-1, Alg. 2, up to ``target`` = s_min) from alpha = 0, dalpha = d0.
    """
    L = prob.L
    alpha, dalpha, t, pieces = 0.0, d0, 0.0, 0
    kind, F = prob.value(alpha, sense)
    if kind == _INFEASIBLE:
        return _WalkEnd("C2", alpha, dalpha, t, pieces)
    if kind == _UNBOUNDED:
        return _WalkEnd("unbounded", alpha, dalpha, t, pieces, -sense * math.inf)
    for _ in range(_MAX_PIECES):
        acc = sense * F                          # current ddalpha
        gF = prob.slope(alpha, F, sense)
        if gF == math.inf:                       # alpha is the right end already
            return _WalkEnd("C2", alpha, dalpha, t, pieces, acc)
        h = prob.extent(alpha, F, gF, sense) if math.isfinite(gF) else math.nan
        if not h > _SLIVER_REL * L:              # nan or no progress
            # Numerical sliver: use the secant to a point slightly ahead.  For a
            # convex F the chord lies inside the polygon, so this is feasible.
            _DIAGNOSTICS["secant"] += 1
            a_hi = prob.right_end()
            if alpha >= a_hi - _SNAP_TOL_REL * L:
                return _WalkEnd("C2", alpha, dalpha, t, pieces, acc)
            h = min(_SECANT_REL * L, 0.5 * (a_hi - alpha))
            k2, F2 = prob.value(alpha + h, sense)
            if k2 != _OPT:
                return _WalkEnd("C2", alpha, dalpha, t, pieces, acc)
            gF = (F2 - F) / h
        gamma = sense * gF
        # C1 (Alg. 1 only): deceleration impossible from here on.
        if sense > 0 and gamma >= 0.0 and acc >= 0.0:
            return _WalkEnd("C1", alpha, dalpha, t, pieces, acc)
        end_kind = "piece"
        if sense > 0 and gamma > 0.0 and acc + gamma * h > 0.0:
            h = -acc / gamma                     # Alg. 1 line 19: truncate at ddalpha = 0
            end_kind = "C1"
        if target is not None and alpha + h >= target:
            h = target - alpha                   # Alg. 2: stop the max walk at s_min
            end_kind = "target"
        stopped, x, dx, dt = _integrate_piece(dalpha, acc, gamma, h)
        pieces += 1
        t += dt
        if stopped:
            return _WalkEnd("stopped", alpha + x, 0.0, t, pieces, acc + gamma * x)
        alpha = target if end_kind == "target" else alpha + h
        dalpha = dx
        if end_kind == "C1":
            return _WalkEnd("C1", alpha, dalpha, t, pieces, 0.0)
        if end_kind == "target":
            return _WalkEnd("target", alpha, dalpha, t, pieces, acc + gamma * h)
        a_hi = prob.right_end()
        if alpha >= a_hi - _SNAP_TOL_REL * L:    # reached the right end with dalpha > 0
            return _WalkEnd("C2", max(alpha, a_hi) if math.isfinite(a_hi) else alpha,
                            dalpha, t, pieces, acc + gamma * h)
        kind, F = prob.value(alpha, sense)
        if kind != _OPT:                          # infeasible just past the piece
            return _WalkEnd("C2", alpha, dalpha, t, pieces, acc + gamma * h)
    raise RuntimeError(f"walk did not terminate within {_MAX_PIECES} pieces")


# ---------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------
def _check_inputs(points, normals, mass):
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    normals = np.atleast_2d(np.asarray(normals, dtype=np.float64))
    if points.shape != normals.shape or points.shape[1] != 3:
        raise ValueError("points and normals must both have shape (K, 3)")
    if not mass > 0.0:
        raise ValueError("mass must be positive")
    return points, normals


def reference_static_equilibrium(com, points, normals, mu, gravity=(0.0, 0.0, -9.81),
                                 tangents=None, mask=None) -> bool:
    """True iff the CoM at ``com`` (m) with zero velocity and zero
    acceleration is in static equilibrium: exists lambda >= 0 with
    ``W lambda = [-g; 0]`` (lever arms relative to com).  One LP."""
    points, normals = _check_inputs(points, normals, 1.0)
    prob = _Problem(com, None, points, normals, mu, gravity, tangents, mask, _LPCounter())
    return prob.static_feasible(0.0)


def reference_capturability(com, com_vel, points, normals, mu, mass=1.0,
                            gravity=(0.0, 0.0, -9.81), tangents=None, mask=None,
                            zero_velocity_tol=1e-9, angular_momentum_rate_max=0.0) -> ReferenceResult:
    """Zero-step capturability of one state (paper Algorithms 1-3, Fig. 3).

    Parameters
    ----------
    com, com_vel : (3,) arrays
        CoM position (m) and velocity (m/s), world frame.
    points, normals : (K, 3) arrays
        Contact points (m) and normals (unit length not required).
    mu : float or (K,) array
        Friction coefficients (4-generator pyramids, see
        :func:`reference_generators`).
    mass : float
        Robot mass (kg).  The result does not depend on it (without a flywheel).
    gravity : (3,) array
        Gravity acceleration vector g (m/s^2).
    tangents : (K, 3) array or None
        Optional first tangent directions of the friction pyramids.
    mask : (K,) bool array or None
        False entries are ignored entirely (no force at that contact).
    zero_velocity_tol : float
        ``||com_vel|| <= zero_velocity_tol`` (m/s) -> "ZERO_VELOCITY".
    angular_momentum_rate_max : float
        Beyond the paper: each component of the rate of change of the
        angular momentum may be up to this (N m) while the CoM moves (a
        flywheel; 0 is the paper's model). It enters the LPs as three
        box-bounded variables in the moment rows; static equilibrium (the
        static region) holds them at 0. The result then depends on ``mass``.

    Returns
    -------
    ReferenceResult
    """
    points, normals = _check_inputs(points, normals, mass)
    com = np.asarray(com, dtype=np.float64).reshape(3)
    com_vel = np.asarray(com_vel, dtype=np.float64).reshape(3)
    counter = _LPCounter()
    speed = float(np.linalg.norm(com_vel))
    nan = math.nan

    def result(status, capturable, margin, alpha_end, dalpha_end, stop_time,
               v, s=None, pieces=0):
        s_min, s_max = s if s is not None else (nan, nan)
        return ReferenceResult(
            status=status, capturable=bool(capturable), margin=float(margin),
            alpha_end=float(alpha_end), dalpha_end=float(dalpha_end),
            stop_time=float(stop_time),
            final_com=com + alpha_end * v, final_com_vel=dalpha_end * v,
            s_min=float(s_min), s_max=float(s_max),
            n_pieces=int(pieces), n_lps=counter.n)

    if speed <= zero_velocity_tol:
        prob = _Problem(com, None, points, normals, mu, gravity, tangents, mask, counter)
        ok = prob.static_feasible(0.0)
        return result("ZERO_VELOCITY", ok, 0.0, 0.0, 0.0, 0.0, np.zeros(3))

    v = com_vel / speed
    prob = _Problem(com, v, points, normals, mu, gravity, tangents, mask, counter,
                    rate_max=angular_momentum_rate_max / mass)
    tol_s = _S_TOL_REL * prob.L

    # ---- Algorithm 1: ddalpha_min walk --------------------------------------
    w = _walk(prob, +1, speed)
    if w.kind == "C1":
        return result("C1", False, -w.dalpha, w.alpha, w.dalpha, w.time, v, pieces=w.pieces)
    if w.kind == "C2":
        return result("C2", False, -w.dalpha, w.alpha, w.dalpha, w.time, v, pieces=w.pieces)
    unbounded = w.kind == "unbounded"
    # Stopped (C3) at alpha_zv; for an unbounded ddalpha_min the CoM stops
    # instantly at alpha = 0.
    alpha_zv = 0.0 if unbounded else w.alpha
    t_zv = 0.0 if unbounded else w.time
    S = prob.static_region()
    if S is None:
        return result("NO_STATIC_REGION", False, 0.0, alpha_zv, 0.0, t_zv, v, pieces=w.pieces)
    s_min, s_max = S
    if s_min - tol_s <= alpha_zv <= s_max + tol_s:                 # C3.1
        if unbounded:
            return result("UNBOUNDED_DECELERATION", True, math.inf, 0.0, 0.0, 0.0, v, S, w.pieces)
        return result("C3.1", True, max(0.0, -w.acc), alpha_zv, 0.0, t_zv, v, S, w.pieces)
    if alpha_zv > s_max:                                            # C3.3 (unhandled)
        return result("C3.3", False, 0.0, alpha_zv, 0.0, t_zv, v, S, w.pieces)

    # ---- Algorithm 2 (C3.2): ddalpha_max walk up to s_min -------------------
    w2 = _walk(prob, -1, speed, target=s_min)
    pieces = w.pieces + w2.pieces
    if w2.kind == "C2":
        return result("C2", False, -w2.dalpha, w2.alpha, w2.dalpha, w2.time, v, S, pieces)
    if w2.kind == "stopped":                                        # C3.2.2
        return result("C3.2.2", False, 0.0, w2.alpha, 0.0, w2.time, v, S, pieces)
    # "target" (reached s_min with dalpha >= 0) or "unbounded" (ddalpha_max =
    # +inf: s_min reachable in zero time) -> C3.2.1.
    kind, Fmin = prob.value(s_min, +1)
    if kind == _UNBOUNDED:
        margin = math.inf
    elif kind == _OPT:
        margin = max(0.0, -Fmin)
    else:                                   # s_min is in S, so feasible: numerical edge
        margin = 0.0
    t_end = 0.0 if w2.kind == "unbounded" else w2.time
    return result("C3.2.1", True, margin, s_min, 0.0, t_end, v, S, pieces)
