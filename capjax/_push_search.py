"""The largest push along a direction: a safeguarded 1-D search on the capturability margin.

:func:`max_push` (safeguarded Newton) and :func:`bisection` (its gradient-free
reference) return, for a batch of states ``...`` and push directions
``(..., 3)``, a :class:`PushResult`: the largest CoM-velocity change ``s``
[m/s] along the unit direction ``d`` that keeps the state capturable, the final
bracket ``[lo, hi]``, a :class:`PushStatus` and evaluation counts; batched and
under ``jit`` with fixed iteration caps (a failure is a status value, never an
exception).

**The margin along a push.** Let ``f(s) = margin(com_vel + s d)``. Where the
label changes from ``C3_1`` (capturable, margin ``-ddalpha_min`` at the stop,
m/s^2) to ``C1`` (not capturable, margin ``-dalpha`` where the deceleration
ran out, m/s), ``f`` is continuous and zero at the crossing ``s*``, but with
infinite slope on both sides: near the end of the walk ``ddalpha_min`` is
linear, ``ddalpha_min ~ -k (alpha* - alpha)``, and the energy balance gives
``f^2 ~ 2 k (E* - |v|^2 / 2)`` before ``s*`` and ``f^2 ~ |v|^2 - 2 E*``
after it (``E*`` the kinetic energy the walk can absorb up to ``alpha*``). So
``f`` behaves like ``+-sqrt(|s - s*|)`` while ``g = f |f|`` is smooth on each
side, with a kink at ``s*`` (``g = k X`` before it, ``X`` after it, with
``X = 2 E* - |v|^2``: the slopes differ by the factor ``k``, 1/s^2). The
same holds on the ``C2`` side of a ``C2`` boundary (``-dalpha`` at the end of
the polygon vanishes like a square root), while the capturable side of such a
boundary (``C3_3_CAPTURABLE`` typically) keeps a margin well above zero: the
margin jumps there. Newton therefore runs on ``g``, from either end of the
bracket (``s - g / g' = s - f / (2 f')``), which converges in one or two steps
on a C3_1 / C1 crossing instead of the linear rate of Newton on ``f``.

**The answer of a push search**, for states capturable at ``s = 0``: ``hi`` is
found by doubling from ``s_init`` up to ``s_cap``, so ``[lo, hi]`` brackets a
label change with ``capturable(lo)`` and ``not capturable(hi)``; both
:func:`max_push` and :func:`bisection` use exactly this bracket and shrink it
to ``hi - lo <= tol``, keeping the invariant; the answer is ``lo`` (capturable
side). The margin need not be monotone in ``s`` (``v + s d`` may pass near
zero velocity, C3.3 swings may settle or not): the answer is then *a* label
change inside the doubling bracket, not necessarily the first one along the
ray, and where the bracket holds several changes Newton and bisection may pick
different ones (:mod:`scripts.study_max_push` counts how often). Evaluations
are counted as calls of :func:`capjax.capturability` per state (the one at
``s = 0`` included); a Newton evaluation is a ``jax.jvp`` of that call.

Derivatives of the margin exist (``custom_jvp``) for C1, C2 and C3_1; other
statuses have zero margin derivatives, and there a point's slope is the secant
through the previous point on the same side of the bracket with the same
status (one-sided secant extrapolation), or none. Every step is guarded: a
Newton point needs a finite, negative ``g'``, must land strictly inside the
bracket, and (rtsafe's test) its step must be at most half the step that
brought its end there; the bracket must halve within ``_WINDOW`` (8)
iterations; otherwise the step is a bisection. Newton's zero is nudged
``tol / 4`` across, so that a converged model closes the bracket from the far
side in one more evaluation; a model that overshot probes back from the far
side (:func:`_newton_candidate`).

Batches: the loops are ``lax.while_loop`` over the whole batch with fixed
caps; once only an eighth of the states still run, they continue as a compact
sub-batch (and so on), so the batch does not pay for its slowest states at
full width.
"""

from __future__ import annotations

import enum
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from capjax._push_eval import _evaluate, _flatten, _unflatten
from capjax.types import GRAVITY, CentroidalState, Config, Status

_GRAVITY = GRAVITY  # the default of every study


class PushStatus(enum.IntEnum):
  """How a push search ended for one state (``PushResult.status``)."""

  #: ``hi - lo <= tol``: ``lo`` capturable, ``hi`` not.
  CONVERGED = 0
  #: Not capturable at ``s = 0`` already: the answer is 0.
  NOT_CAPTURABLE = 1
  #: Still capturable at ``s_cap``: the answer is ``s_cap`` (a lower bound).
  AT_CAP = 2
  #: ``max_steps`` iterations were not enough; ``[lo, hi]`` is still a valid
  #: bracket (``lo`` capturable, ``hi`` not, or ``hi = s_cap`` unknown).
  MAX_STEPS = 3
  #: The direction is zero or not finite: the answer is 0.
  INVALID_DIRECTION = 4


class PushResult(NamedTuple):
  """What :func:`max_push` and :func:`bisection` return (leading dims ``...``).

  Attributes:
    s: ``(...)`` the largest velocity change along ``d`` found capturable
      [m/s] (``lo``; 0 when not capturable at rest, ``s_cap`` at the cap).
    lo, hi: ``(...)`` the final bracket [m/s]: ``lo`` capturable, ``hi`` not
      (``hi = s_cap`` and unevaluated where no label change was found).
    status: ``(...)`` int32 :class:`PushStatus`.
    converged: ``(...)`` bool, ``status == CONVERGED``.
    n_evals: ``(...)`` int32 calls of the capturability function for this
      state (the one at ``s = 0`` included).
    n_newton: ``(...)`` int32 evaluations placed by a Newton model (its
      points and their probes; the rest are bracketing and bisection; 0 for
      bisection).
    n_iterations: ``()`` int32 iterations of the batched loop (its slowest
      state; the evaluation at ``s = 0`` is the first).
    margin_lo, margin_hi: ``(...)`` the margin at ``lo`` [m/s^2] and ``hi`` [m/s].
    status_lo, status_hi: ``(...)`` int32 :class:`capjax.Status` at ``lo`` and
      ``hi`` (0 where not evaluated).
    grad_lo, grad_hi: ``(..., 3)`` d margin / d com_vel at ``lo`` [1/s] and
      ``hi`` [-]; zeros unless ``with_grad`` (bisection: always zeros).
  """

  s: jax.Array
  lo: jax.Array
  hi: jax.Array
  status: jax.Array
  converged: jax.Array
  n_evals: jax.Array
  n_newton: jax.Array
  n_iterations: jax.Array
  margin_lo: jax.Array
  margin_hi: jax.Array
  status_lo: jax.Array
  status_hi: jax.Array
  grad_lo: jax.Array
  grad_hi: jax.Array



class _Search(NamedTuple):
  """Per-state carry of a push search (bracketing, then refinement)."""

  lo: jax.Array
  hi: jax.Array
  q: jax.Array  # the next bracketing query [m/s]
  phase: jax.Array  # _START, _BRACKET, _REFINE or _DONE
  status: jax.Array  # PushStatus
  g_lo: jax.Array  # g = f |f| at lo, and its derivative along s
  dg_lo: jax.Array
  g_hi: jax.Array
  dg_hi: jax.Array
  m_lo: jax.Array
  m_hi: jax.Array
  st_lo: jax.Array
  st_hi: jax.Array
  grad_lo: jax.Array
  grad_hi: jax.Array
  k_lo: jax.Array  # points the lo / hi model gave since that end last moved
  k_hi: jax.Array
  p_lo: jax.Array  # length of the Newton step that moved lo / hi (inf if none did)
  p_hi: jax.Array
  widths: jax.Array  # (B, _WINDOW) bracket widths of the last refinement iterations
  n_evals: jax.Array
  n_newton: jax.Array


# Phases of a push search: evaluate s = 0, double to bracket, refine, done.
_START, _BRACKET, _REFINE, _DONE = range(4)

#: The bracket must halve within this many refinement iterations, or the next
#: one is a bisection: a bound on how long Newton may stall.
_WINDOW = 8
#: Growth factor of the probes of a model whose Newton point overshot, and
#: how many it may make.
_PROBE_GROWTH = 8.0
_MAX_PROBES = 3
#: A model whose Newton step is at most this many ``tol`` may probe without an
#: error estimate (``_MAX_PROBES`` probes cost less than the bisections).
_CLOSE = 64.0
#: Compaction of the last running states: each stage keeps 1 / _COMPACT of the
#: lanes, down to _MIN_COMPACT.
_COMPACT = 8
_MIN_COMPACT = 32


def _newton_candidate(s, g, dg, toward, k, p_prev, lo, hi, tol):
  """The next point from the Newton model of ``g`` at one end of the bracket.

  ``s``: that end; ``toward``: +1 from ``lo`` (towards ``hi``), -1 from ``hi``;
  ``k``: how many points this model already gave without its end moving;
  ``p_prev``: the length of the Newton step that brought this end here (inf
  if it was not one of this end's own Newton steps).

  The first point (``k = 0``) is Newton's zero ``r`` nudged ``tol / 4`` past
  it, so that a converged model lands on the far side and closes the bracket
  from there; as in rtsafe, its step ``p = |r - s|`` must be at most half of
  ``p_prev`` (Newton converging). If it landed on the far side (Newton
  overshot), the end did not move and the zero lies between ``r`` and the
  end. Quadratic convergence, ``p ~ K p_prev^2``, puts the error of ``r`` at
  about ``e = p^3 / p_prev^2``; the model then probes at ``r`` moved back
  towards its end by ``max(tol/2, 2 e)`` times 1, 8, 64 (at most
  ``_MAX_PROBES`` probes) until a probe lands on its side (that end moves,
  ``k = 0`` again). Without ``p_prev`` there is no error estimate: the probes
  start at ``tol/2`` and only a model within ``_CLOSE * tol`` of its zero
  makes them.

  Returns ``(point, step, ok)``: ``step`` is ``p`` (the trust in the model: its
  error grows like the step squared); ``ok`` needs a finite, negative ``g'``
  and a point strictly inside ``(lo, hi)``.
  """
  ok = jnp.isfinite(g) & jnp.isfinite(dg) & (dg < 0)
  r = s - g / jnp.where(ok, dg, -1.0)
  step = jnp.abs(r - s)
  known = jnp.isfinite(p_prev) & (p_prev > 0)
  err = jnp.where(known, step * (step / jnp.where(known, p_prev, 1.0)) ** 2, 0.0)
  back = jnp.maximum(0.5 * tol, 2 * err) * jnp.power(_PROBE_GROWTH, jnp.maximum(k - 1, 0).astype(r.dtype))
  c = jnp.where(k == 0, r + toward * tol / 4, r - toward * back)
  fresh_ok = (k == 0) & (step <= 0.5 * p_prev)
  # Without an error estimate, probing only pays when the model is already close.
  probe_ok = (k > 0) & (k <= _MAX_PROBES) & (known | (step <= _CLOSE * tol))
  ok = ok & (c > lo) & (c < hi) & (fresh_ok | probe_ok)
  return c, step, ok


def _search(state: CentroidalState, d, s_init, gravity, tol, s_cap, *, newton: bool, with_grad: bool, max_steps,
            config: Config) -> PushResult:
  """The bracketing push search on a flat batch ``(B,)``; see :func:`max_push`."""
  dt = state.com.dtype
  B = state.com.shape[0]
  eval_mode = ("grad" if with_grad else "jvp") if newton else "value"
  zero = jnp.zeros(B, dt)
  inf = zero + jnp.inf
  i0 = jnp.zeros(B, jnp.int32)
  bad_d = ~jnp.all(jnp.isfinite(d), -1) | (jnp.sum(d * d, -1) == 0)
  d = jnp.where(bad_d[:, None], 0.0, d)
  tol = jnp.asarray(tol, dt)
  s_cap = jnp.asarray(s_cap, dt)

  s_init = jnp.where(jnp.isfinite(s_init) & (s_init > 0), s_init, 1.0)
  # Phase 0 evaluates s = 0 (inside the loop: one copy of the engine to compile, not two).
  carry = _Search(
      lo=zero, hi=zero + s_cap, q=jnp.minimum(s_init, s_cap), phase=jnp.where(bad_d, _DONE, _START).astype(jnp.int32),
      status=jnp.where(bad_d, PushStatus.INVALID_DIRECTION, PushStatus.MAX_STEPS).astype(jnp.int32),
      g_lo=zero, dg_lo=zero, g_hi=zero, dg_hi=zero, m_lo=zero, m_hi=zero, st_lo=i0, st_hi=i0,
      grad_lo=jnp.zeros_like(d), grad_hi=jnp.zeros_like(d), k_lo=i0, k_hi=i0, p_lo=inf, p_hi=inf,
      widths=jnp.full((B, _WINDOW), jnp.inf, dt), n_evals=i0, n_newton=i0)

  def query(c: _Search):
    """The point each state evaluates next, which model gave it (0 none, 1 lo, 2 hi) and its step."""
    bis = 0.5 * (c.lo + c.hi)
    i0, inf = jnp.zeros_like(c.phase), jnp.full_like(c.lo, jnp.inf)
    fixed = jnp.where(c.phase == _START, 0.0, jnp.where(c.phase == _BRACKET, c.q, c.lo))
    if not newton:
      return jnp.where(c.phase == _REFINE, bis, fixed), i0, inf
    c_lo, p_lo, ok_lo = _newton_candidate(c.lo, c.g_lo, c.dg_lo, 1.0, c.k_lo, c.p_lo, c.lo, c.hi, tol)
    c_hi, p_hi, ok_hi = _newton_candidate(c.hi, c.g_hi, c.dg_hi, -1.0, c.k_hi, c.p_hi, c.lo, c.hi, tol)
    # A fresh model beats a probing one; between two of a kind, the shorter
    # Newton step (the smaller expected error) wins.
    rank = lambda ok, k, p: jnp.where(ok, jnp.where(k == 0, 0.0, 1.0) * 1e30 + p, jnp.inf)
    r_lo, r_hi = rank(ok_lo, c.k_lo, p_lo), rank(ok_hi, c.k_hi, p_hi)
    use_lo = ok_lo & (r_lo <= r_hi)
    use_hi = ok_hi & ~use_lo
    # The bracket must halve within _WINDOW iterations.
    guard = ~(c.hi - c.lo > 0.5 * c.widths[:, -1]) & (c.phase == _REFINE)
    use_lo, use_hi = use_lo & guard, use_hi & guard
    q = jnp.where(c.phase == _REFINE, jnp.where(use_lo, c_lo, jnp.where(use_hi, c_hi, bis)), fixed)
    model = jnp.where(use_lo, 1, jnp.where(use_hi, 2, 0)).astype(jnp.int32)
    return q, model, jnp.where(use_lo, p_lo, jnp.where(use_hi, p_hi, inf))

  def body(c: _Search, st: CentroidalState, dd) -> _Search:
    """One evaluation per state of the (sub-)batch ``st``, ``dd``."""
    q, model, step = query(c)
    live = c.phase != _DONE
    e = _evaluate(st, st.com_vel + q[:, None] * dd, dd, gravity, config, eval_mode)
    g = e.margin * jnp.abs(e.margin)
    dg = 2 * jnp.abs(e.margin) * e.dds
    up = live & e.capturable  # q is capturable: it becomes lo
    down = live & ~e.capturable & (c.phase != _START)  # it becomes hi
    start, bracket, refine = live & (c.phase == _START), live & (c.phase == _BRACKET), live & (c.phase == _REFINE)
    if newton:
      # Statuses without margin derivatives (C3_2_1, C3_3_*, ...): the slope of
      # the secant through the previous point on the same side, if it had the
      # same status (one-sided secant extrapolation instead of bisection).
      exact = (e.status == Status.C1) | (e.status == Status.C2) | (e.status == Status.C3_1)
      s_old = jnp.where(up, c.lo, c.hi)
      g_old = jnp.where(up, c.g_lo, c.g_hi)
      same = ~start & (e.status == jnp.where(up, c.st_lo, c.st_hi)) & (q != s_old)
      secant = (g - g_old) / jnp.where(same, q - s_old, 1.0)
      dg = jnp.where(exact, dg, jnp.where(same, secant, 0.0))
    lo = jnp.where(up, q, c.lo)
    hi = jnp.where(down, q, c.hi)
    upv = lambda new, old: jnp.where(up, new, old)
    dnv = lambda new, old: jnp.where(down, new, old)
    # Start: not capturable at rest ends the search. Bracketing: capturable at
    # q -> double (or stop at the cap); not -> refine.
    fallen = start & ~e.capturable
    at_cap = bracket & up & (q >= s_cap)
    # hi must have been evaluated (not the cap's placeholder) to count.
    conv = (refine | down) & (hi - lo <= jnp.maximum(tol, 4 * jnp.finfo(dt).eps * jnp.abs(hi)))
    phase = jnp.where(fallen | at_cap | conv, _DONE,
                      jnp.where(start, _BRACKET, jnp.where(bracket & down, _REFINE, c.phase))).astype(jnp.int32)
    status = jnp.where(fallen, PushStatus.NOT_CAPTURABLE, jnp.where(
        at_cap, PushStatus.AT_CAP, jnp.where(conv, PushStatus.CONVERGED, c.status))).astype(jnp.int32)
    widths = jnp.concatenate([(c.hi - c.lo)[:, None], c.widths[:, :-1]], axis=1)
    new = _Search(
        lo=lo, hi=hi, q=jnp.where(bracket & up, jnp.minimum(2 * q, s_cap), c.q), phase=phase, status=status,
        g_lo=upv(g, c.g_lo), dg_lo=upv(dg, c.dg_lo), g_hi=dnv(g, c.g_hi), dg_hi=dnv(dg, c.dg_hi),
        m_lo=upv(e.margin, c.m_lo), m_hi=dnv(e.margin, c.m_hi), st_lo=upv(e.status, c.st_lo),
        st_hi=dnv(e.status, c.st_hi), grad_lo=jnp.where(up[:, None], e.grad, c.grad_lo),
        grad_hi=jnp.where(down[:, None], e.grad, c.grad_hi),
        k_lo=jnp.where(up, 0, c.k_lo + (model == 1)).astype(jnp.int32),
        k_hi=jnp.where(down, 0, c.k_hi + (model == 2)).astype(jnp.int32),
        # An end moved by its own fresh Newton step remembers the step (rtsafe's test).
        p_lo=jnp.where(up, jnp.where((model == 1) & (c.k_lo == 0), step, jnp.inf), c.p_lo),
        p_hi=jnp.where(down, jnp.where((model == 2) & (c.k_hi == 0), step, jnp.inf), c.p_hi),
        widths=jnp.where(refine[:, None], widths, c.widths),
        n_evals=c.n_evals + live.astype(jnp.int32), n_newton=c.n_newton + (live & (model > 0)).astype(jnp.int32))
    return new

  def run(c: _Search, it, st, dd, stop_at: int):
    """Iterates until at most ``stop_at`` states still run (or the step cap)."""
    cond = lambda x: (jnp.sum(x[0].phase != _DONE) > stop_at) & (x[1] < max_steps)
    return jax.lax.while_loop(cond, lambda x: (body(x[0], st, dd), x[1] + 1), (c, it))

  # A vmapped loop runs as long as its slowest lane, and finished lanes still
  # pay for their evaluations: once few states are left, they go on as a
  # compact sub-batch (gathered, iterated, scattered back), in stages of
  # B / 8, B / 64, ... (as the engine does for its C3.3 restarts).
  sizes = [B]
  while sizes[-1] // _COMPACT >= _MIN_COMPACT:
    sizes.append(sizes[-1] // _COMPACT)

  def stage(c, it, st, dd, level):
    if level + 1 == len(sizes):
      return run(c, it, st, dd, 0)
    m = sizes[level + 1]
    c, it = run(c, it, st, dd, m)
    n = c.lo.shape[0]
    idx = jnp.nonzero(c.phase != _DONE, size=m, fill_value=n)[0]
    pick = lambda x: x[jnp.minimum(idx, n - 1)]
    sub_c = jax.tree_util.tree_map(pick, c)
    sub_c = sub_c._replace(phase=jnp.where(idx < n, sub_c.phase, _DONE))  # padding lanes idle
    sub_c, it = stage(sub_c, it, jax.tree_util.tree_map(pick, st), pick(dd), level + 1)
    c = jax.tree_util.tree_map(lambda x, y: x.at[idx].set(y, mode="drop"), c, sub_c)
    return c, it

  c, it = stage(carry, jnp.zeros((), jnp.int32), state, d, 0)
  s = jnp.where(c.status == PushStatus.AT_CAP, s_cap, c.lo)
  s = jnp.where((c.status == PushStatus.NOT_CAPTURABLE) | (c.status == PushStatus.INVALID_DIRECTION), 0.0, s)
  return PushResult(s=s, lo=c.lo, hi=c.hi, status=c.status, converged=c.status == PushStatus.CONVERGED,
                    n_evals=c.n_evals, n_newton=c.n_newton, n_iterations=it, margin_lo=c.m_lo, margin_hi=c.m_hi,
                    status_lo=c.st_lo, status_hi=c.st_hi, grad_lo=c.grad_lo, grad_hi=c.grad_hi)


@functools.partial(jax.jit, static_argnames=("newton", "with_grad", "config"))
def _search_jit(state, direction, s_init, gravity, tol, s_cap, newton, with_grad, max_steps, config):
  batch, flat, (d, s0) = _flatten(state, (direction, 1), (s_init, 0))
  dt = flat.com.dtype
  d = d.astype(dt)
  norm = jnp.linalg.norm(d, axis=-1, keepdims=True)
  d = d / jnp.where(norm > 0, norm, 1.0)
  res = _search(flat, d, s0.astype(dt), jnp.asarray(gravity, dt), tol, s_cap, newton=newton, with_grad=with_grad,
                max_steps=max_steps, config=config)
  return _unflatten(batch, res)


def _prepare(state: CentroidalState, direction, s_init):
  dt = jnp.asarray(state.com).dtype
  if not jnp.issubdtype(dt, jnp.floating):
    dt = jnp.result_type(float)
  direction = jnp.asarray(direction, dt)
  s_init = jnp.asarray(1.0 if s_init is None else s_init, dt)
  return direction, s_init


def max_push(state: CentroidalState, direction, *, s_init=None, tol: float = 1e-6, s_cap: float = 20.0,
             max_steps: int = 100, gravity=_GRAVITY, with_grad: bool = False, config: Config = Config()) -> PushResult:
  """The largest CoM-velocity change along ``direction`` that keeps ``state`` capturable (safeguarded Newton).

  Solves for the label change of ``f(s) = margin(com_vel + s d)``, ``s >= 0``,
  ``d = direction / |direction|``: the bracket ``[lo, hi]`` (``lo`` capturable,
  ``hi`` not) comes from doubling ``s_init`` up to ``s_cap``; then each
  iteration takes a Newton step on ``g = f |f|`` (smooth on each side of a
  C3_1 / C1 crossing, see the module docstring) from the end of the bracket
  whose model is fresher and whose step is shorter, nudged ``tol / 4`` past
  the predicted zero, when its derivative is usable and the guards hold, and a
  bisection step otherwise. Stops at ``hi - lo <= tol``; the answer is the
  capturable end ``lo``.

  Args:
    state: a :class:`capjax.CentroidalState`, leading dims ``...``.
    direction: ``(..., 3)`` push direction (normalized here) [-].
    s_init: ``(...)`` or scalar first bracketing guess [m/s] (default 1).
    tol: bracket width at which to stop [m/s].
    s_cap: largest push tried [m/s].
    max_steps: cap on the loop's iterations (bracketing and refinement).
    gravity: ``(3,)`` [m/s^2].
    with_grad: also return ``d margin / d com_vel`` at ``lo`` and ``hi``
      (three forward tangents per evaluation instead of one).
    config: engine settings.

  Returns:
    A :class:`PushResult` with leading dims ``...``; ``s`` is the answer [m/s].
  """
  direction, s_init = _prepare(state, direction, s_init)
  return _search_jit(state, direction, s_init, gravity, tol, s_cap, True, with_grad, max_steps, config)


def bisection(state: CentroidalState, direction, *, s_init=None, tol: float = 1e-6, s_cap: float = 20.0,
              max_steps: int = 100, gravity=_GRAVITY, config: Config = Config()) -> PushResult:
  """:func:`max_push` by plain halving of the same bracket (no derivatives): the reference.

  Same arguments and result as :func:`max_push`; ``n_newton`` is 0 and the
  gradients are zeros.
  """
  direction, s_init = _prepare(state, direction, s_init)
  return _search_jit(state, direction, s_init, gravity, tol, s_cap, False, False, max_steps, config)
