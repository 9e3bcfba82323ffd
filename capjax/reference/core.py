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

The code lives in :mod:`capjax.reference._cones` (friction cones),
:mod:`capjax.reference._polygon` (the LPs, the tolerances) and
:mod:`capjax.reference._walks` (the walks and their integration); this module
holds the result type, the decision tree and the public functions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._cones import reference_generators
from ._polygon import _DIAGNOSTICS  # noqa: F401  (the fallback counts, read by the tests)
from ._polygon import _OPT, _S_TOL_REL, _UNBOUNDED, _LPCounter, _Problem
from ._walks import _walk, integrate_lds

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
