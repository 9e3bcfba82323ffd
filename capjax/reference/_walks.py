"""The walks along the piecewise-linear acceleration bounds, and the closed-form integration of their pieces.

:func:`_integrate_piece` integrates ``ddx = a + gamma x`` from ``x = 0``,
``dx = d > 0`` up to ``x = L`` or the stop ``dx = 0`` in closed form
(Appendix B, Algorithm 3), returning ``(stopped, x_end, dx_end, dt)``;
:func:`integrate_lds` is its public form in ``alpha``. :func:`_walk` runs
Algorithm 1 (``ddalpha_min``, ``sense = +1``) or Algorithm 2 (``ddalpha_max``
up to a target, ``sense = -1``) over the pieces of a :class:`_Problem` and
returns a :class:`_WalkEnd` (how it ended, the 1-D state, time, pieces).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ._polygon import (_DIAGNOSTICS, _GAMMA_ZERO, _INFEASIBLE, _MAX_PIECES, _OPT, _SECANT_REL, _SLIVER_REL,
                       _SNAP_TOL_REL, _UNBOUNDED, _Problem)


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
