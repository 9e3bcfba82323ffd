"""The (alpha, ddalpha) polygon of one state, accessed through HiGHS LPs (float64 NumPy/SciPy).

:class:`_Problem` builds, for one state (CoM ``(3,)``, a push direction
``(3,)``, contacts ``(K, 3)``), the LP family ``F(alpha) = min z s.t.
W lambda - sense e z = b0 + b1 alpha`` and answers the three questions a piece
of a walk needs: the value ``F(alpha)``, the right slope (dual LP on the
optimal face) and the extent of the linear piece; also static feasibility and
the static region ``[s_min, s_max]``. :func:`_solve` is the one ``linprog``
call (tight tolerances, confirmation of infeasibility, presolve fallbacks),
returning ``(kind, x, fun)`` with ``kind`` one of ``_OPT``, ``_INFEASIBLE``,
``_UNBOUNDED``; :class:`_LPCounter` counts the calls. The tolerances of the
whole reference, and the counts of its numerical fallbacks
(``_DIAGNOSTICS``), are defined here.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from scipy.optimize import linprog

from ._cones import reference_generators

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
