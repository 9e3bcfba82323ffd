"""Gradient-based studies on the capturability margin: pushes and contact placement.

Three questions, each answered batched and under ``jit`` with fixed iteration
caps (a failure is a status value, never an exception):

1. :func:`max_push`: the largest CoM-velocity change ``s`` along a unit
   direction ``d`` that keeps a state capturable, by a safeguarded Newton
   iteration on the margin; :func:`bisection` is the gradient-free reference.
2. :func:`worst_push`: the smallest velocity change, over all 3-D directions,
   that makes a state not capturable (multi-start optax on the sphere, with the
   derivative of :func:`max_push`'s answer from the implicit function theorem).
3. :func:`optimize_contact`: moves one contact (a hand on a wall) with optax
   to maximize the mean margin over a fixed set of pushed states;
   :func:`grid_search_contact` checks it without gradients.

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
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from capjax.capturability import capturability
from capjax.cones import concat_contacts, rectangle_contacts
from capjax.types import GRAVITY, CentroidalState, Config, Contacts, Status, _pytree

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


# ---------------------------------------------------------------------------
# Batching helpers.


def _flatten(state: CentroidalState, *extra):
  """Broadcasts ``state`` and ``extra`` arrays ``(..., 3)`` / ``(...)`` to one batch; flattens it.

  Returns ``(batch_shape, flat_state, flat_extras)``; ``extra`` entries may be
  ``None`` (kept) or have trailing dims given as ``(array, n_trailing)``.
  """
  shapes = [jnp.shape(state.com)[:-1], jnp.shape(state.com_vel)[:-1], jnp.shape(state.mass),
            jnp.shape(state.contacts.points)[:-2]]
  for x, nt in extra:
    if x is not None:
      shapes.append(jnp.shape(x)[:len(jnp.shape(x)) - nt])
  batch = tuple(jnp.broadcast_shapes(*shapes))
  n = math.prod(batch)

  def bc(x, nt):
    x = jnp.asarray(x)
    tail = x.shape[x.ndim - nt:] if nt else ()
    return jnp.broadcast_to(x, batch + tail).reshape((n,) + tail)

  c = state.contacts
  contacts = Contacts(points=bc(c.points, 2), normals=bc(c.normals, 2), mu=bc(c.mu, 1), mask=bc(c.mask, 1),
                      tangents=None if c.tangents is None else bc(c.tangents, 2))
  flat = CentroidalState(com=bc(state.com, 1), com_vel=bc(state.com_vel, 1), mass=bc(state.mass, 0),
                         contacts=contacts)
  return batch, flat, [None if x is None else bc(x, nt) for x, nt in extra]


def _unflatten(batch, tree):
  return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]) if x.ndim else x, tree)


class _Eval(NamedTuple):
  """One evaluation of the margin along the push, per state ``(B,)``."""

  capturable: jax.Array
  margin: jax.Array
  status: jax.Array
  dds: jax.Array  # d margin / d s [1/s or -], 0 without derivatives
  grad: jax.Array  # (B, 3) d margin / d com_vel, 0 unless with_grad


def _evaluate(state: CentroidalState, v, d, gravity, config: Config, mode: str) -> _Eval:
  """The engine at CoM velocities ``v`` ``(B, 3)``; derivatives along ``d`` per ``mode``.

  ``mode``: ``"value"`` (no derivative), ``"jvp"`` (``d margin/d s`` along
  ``d``) or ``"grad"`` (the full ``d margin / d com_vel`` by three forward
  tangents, and its projection on ``d``).
  """
  f = lambda vv: capturability(state.com, vv, state.contacts, state.mass, gravity, config=config)
  zeros3 = jnp.zeros_like(v)
  if mode == "value":
    r = f(v)
    return _Eval(r.capturable, r.margin, r.status, jnp.zeros_like(r.margin), zeros3)
  if mode == "jvp":
    r, t = jax.jvp(f, (v,), (d,))
    dds = t.margin
    grad = zeros3
  else:
    r = f(v)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=v.dtype)[:, None, :], (3,) + v.shape)
    # Three forward tangents: the loops (on stop_gradient data) run once per tangent
    # batch; the replay is what the tangents pay for.
    cols = jax.vmap(lambda t: jax.jvp(lambda vv: f(vv).margin, (v,), (t,))[1])(eye)  # (3, B)
    grad = jnp.moveaxis(cols, 0, -1)
    dds = jnp.sum(grad * d, -1)
  clean = lambda x: jnp.where(jnp.isfinite(x), x, 0.0)
  return _Eval(r.capturable, r.margin, r.status, clean(dds), clean(grad))


# ---------------------------------------------------------------------------
# Study 1: the largest push along a direction.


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


def push_sensitivity(result: PushResult, direction):
  """The derivative of :func:`max_push`'s answer with respect to the push direction (implicit function theorem).

  At the label change ``f(v + s* d) = 0`` (``g = f |f|`` is smooth on each
  side of it), a tangent change ``delta`` of the unit direction moves the
  crossing by ``ds* = -s* grad f . delta / (grad f . d)``: the ratio is the
  same for ``f`` and ``g``, so either end of the final bracket gives it. The
  ``hi`` end is used when its status is C1 or C2 (exact derivatives, and a
  margin that vanishes at the crossing on both kinds of boundary), else the
  ``lo`` end when it is C3_1; needs ``result`` from ``max_push(...,
  with_grad=True)``.

  Args:
    result: the :class:`PushResult`, leading dims ``...``.
    direction: ``(..., 3)`` the directions it was computed for.

  Returns:
    ``(grad, ok)``: ``grad`` ``(..., 3)`` d s* / d direction, tangent to the
    unit sphere at ``d`` [m/s per unit of direction]; ``ok`` ``(...)`` bool
    (False, and ``grad`` zero, where no end has a usable derivative or the
    search did not converge).
  """
  d = jnp.asarray(direction, result.s.dtype)
  d = d / jnp.maximum(jnp.linalg.norm(d, axis=-1, keepdims=True), 1e-30)
  dot_hi = jnp.sum(result.grad_hi * d, -1)
  dot_lo = jnp.sum(result.grad_lo * d, -1)
  exact_hi = (result.status_hi == Status.C1) | (result.status_hi == Status.C2)
  use_hi = exact_hi & (dot_hi < 0) & jnp.isfinite(dot_hi)
  use_lo = ~use_hi & (result.status_lo == Status.C3_1) & (dot_lo < 0) & jnp.isfinite(dot_lo)
  ok = result.converged & (use_hi | use_lo)
  grad_f = jnp.where(use_hi[..., None], result.grad_hi, result.grad_lo)
  dot = jnp.where(use_hi, dot_hi, dot_lo)
  s = jnp.where(use_hi, result.hi, result.lo)
  g = -s[..., None] * grad_f / jnp.where(ok, dot, -1.0)[..., None]
  g = g - jnp.sum(g * d, -1, keepdims=True) * d  # on the sphere's tangent plane
  g = jnp.where(ok[..., None] & jnp.all(jnp.isfinite(g), -1, keepdims=True), g, 0.0)
  return g, ok & jnp.all(g == g, -1)


def fibonacci_sphere(n: int, dtype=None) -> jax.Array:
  """``n`` nearly uniform unit vectors ``(n, 3)`` on the sphere (the Fibonacci lattice)."""
  dtype = dtype or jnp.result_type(float)
  i = jnp.arange(n, dtype=dtype) + 0.5
  z = 1.0 - 2.0 * i / n
  r = jnp.sqrt(jnp.maximum(1.0 - z * z, 0.0))
  phi = jnp.pi * (3.0 - jnp.sqrt(5.0)) * i
  return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), z], -1).astype(dtype)


def circle_directions(n: int, dtype=None) -> jax.Array:
  """``n`` evenly spaced horizontal unit vectors ``(n, 3)``."""
  dtype = dtype or jnp.result_type(float)
  a = 2 * jnp.pi * (jnp.arange(n, dtype=dtype) + 0.5) / n
  return jnp.stack([jnp.cos(a), jnp.sin(a), jnp.zeros_like(a)], -1)


# ---------------------------------------------------------------------------
# Study 2: the worst push over all directions.


class WorstPushResult(NamedTuple):
  """What :func:`worst_push` returns (leading dims ``...``, ``K = n_starts``).

  Attributes:
    s: ``(...)`` the smallest :func:`max_push` distance found over the
      directions tried [m/s]: the size of the worst push (an upper bound on the
      true minimum over directions). 0 for states not capturable at rest.
    direction: ``(..., 3)`` the unit direction that gave ``s``.
    status: ``(...)`` int32 :class:`PushStatus` of that direction's search
      (``AT_CAP``: every direction tried stayed capturable up to ``s_cap``).
    converged: ``(...)`` bool, ``status == CONVERGED``.
    s_starts: ``(..., K)`` the best distance of each start [m/s].
    directions: ``(..., K, 3)`` the best direction of each start.
    history: ``(n_steps, ...)`` ``s`` as it was after each step [m/s].
    path: ``(n_steps, ..., K, 3)`` the direction each start evaluated at each step.
    n_steps: ``()`` int32 optimizer steps (each start evaluates one direction per step).
    n_evals: ``(...)`` int32 calls of the capturability function, all starts
      and steps together.
    n_grad: ``(...)`` int32 (start, step) pairs that had an exact
      implicit-function gradient (the others took a zero gradient).
  """

  s: jax.Array
  direction: jax.Array
  status: jax.Array
  converged: jax.Array
  s_starts: jax.Array
  directions: jax.Array
  history: jax.Array
  path: jax.Array
  n_steps: jax.Array
  n_evals: jax.Array
  n_grad: jax.Array


def _normalize(u):
  return u / jnp.maximum(jnp.linalg.norm(u, axis=-1, keepdims=True), 1e-30)


@functools.partial(jax.jit, static_argnames=("n_starts", "n_steps", "horizontal", "max_steps", "config"))
def _worst_push_jit(state, gravity, learning_rate, tol, s_cap, warm, n_starts, n_steps, horizontal, max_steps,
                    config):
  batch, flat, _ = _flatten(state)
  dt = flat.com.dtype
  B, K = flat.com.shape[0], n_starts
  rep = jax.tree_util.tree_map(lambda x: jnp.repeat(x, K, axis=0), flat)
  starts = circle_directions(K, dt) if horizontal else fibonacci_sphere(K, dt)
  u0 = jnp.tile(starts, (B, 1))  # (B K, 3), start j of state b at row b K + j
  plane = jnp.array([1.0, 1.0, 0.0 if horizontal else 1.0], dt)
  sched = optax.cosine_decay_schedule(learning_rate, n_steps, alpha=0.02)
  opt = optax.adam(sched)
  gravity = jnp.asarray(gravity, dt)
  inf = jnp.full(B * K, jnp.inf, dt)

  def step(carry, i):
    u, opt_state, s_prev, best_s, best_d, best_st, n_evals, n_grad = carry
    d = _normalize(u * plane)
    # Warm start: the last distance, a little beyond (the bracket then usually
    # comes from one evaluation, with Newton models on both ends).
    s0 = jnp.where(jnp.isfinite(s_prev) & (s_prev > 0), s_prev * (1.0 + warm), 1.0)
    r = _search(rep, d, s0, gravity, tol, s_cap, newton=True, with_grad=True, max_steps=max_steps, config=config)
    g, ok = push_sensitivity(r, d)
    g = g * plane
    # An answer that is a valid distance: converged, or capturable up to the cap.
    valid = (r.status == PushStatus.CONVERGED) | (r.status == PushStatus.AT_CAP)
    s_val = jnp.where(valid, r.s, jnp.inf)
    better = s_val < best_s
    best_s = jnp.where(better, s_val, best_s)
    best_d = jnp.where(better[:, None], d, best_d)
    best_st = jnp.where(better | (i == 0), r.status, best_st)
    updates, opt_state = opt.update(g, opt_state, u)
    u = _normalize(optax.apply_updates(u, updates) * plane)
    hist = jnp.min(best_s.reshape(B, K), axis=1)
    carry = (u, opt_state, jnp.where(valid, r.s, s_prev), best_s, best_d, best_st, n_evals + r.n_evals,
             n_grad + ok.astype(jnp.int32))
    return carry, (hist, d.reshape(B, K, 3))

  carry0 = (u0, opt.init(u0), inf, inf, u0, jnp.zeros(B * K, jnp.int32), jnp.zeros(B * K, jnp.int32),
            jnp.zeros(B * K, jnp.int32))
  (u, _, _, best_s, best_d, best_st, n_evals, n_grad), (hist, path) = jax.lax.scan(step, carry0, jnp.arange(n_steps))
  s_starts = best_s.reshape(B, K)
  j = jnp.argmin(s_starts, axis=1)
  take = lambda x: jnp.take_along_axis(x.reshape((B, K) + x.shape[1:]),
                                       j.reshape((B, 1) + (1,) * (x.ndim - 1)), axis=1)[:, 0]
  status = take(best_st)
  s = take(best_s)
  # Not capturable at rest: every start says so; the worst push is 0.
  s = jnp.where(status == PushStatus.NOT_CAPTURABLE, 0.0, jnp.where(jnp.isfinite(s), s, 0.0))
  out = WorstPushResult(
      s=s, direction=take(best_d), status=status, converged=status == PushStatus.CONVERGED,
      s_starts=jnp.where(jnp.isfinite(s_starts), s_starts, 0.0), directions=best_d.reshape(B, K, 3),
      history=jnp.moveaxis(jnp.where(jnp.isfinite(hist), hist, 0.0), 0, 1), path=jnp.moveaxis(path, 0, 1),
      n_steps=jnp.zeros(B, jnp.int32), n_evals=n_evals.reshape(B, K).sum(1), n_grad=n_grad.reshape(B, K).sum(1))
  res = _unflatten(batch, out)  # every field has the batch first here
  # The step axis first, as documented.
  return res._replace(history=jnp.moveaxis(res.history, len(batch), 0), path=jnp.moveaxis(res.path, len(batch), 0),
                      n_steps=jnp.asarray(n_steps, jnp.int32))


def worst_push(state: CentroidalState, *, n_starts: int = 8, n_steps: int = 30, learning_rate: float = 0.1,
               horizontal: bool = False, tol: float = 1e-6, s_cap: float = 20.0, warm: float = 0.02,
               max_steps: int = 100, gravity=_GRAVITY, config: Config = Config()) -> WorstPushResult:
  """The smallest CoM-velocity change, over all directions, that makes ``state`` not capturable.

  Minimizes ``s*(d)`` (:func:`max_push`'s answer) over unit directions ``d``:
  3-D pushes on the whole sphere (the paper's pushes are velocity changes in
  3-D), or horizontal ones (``horizontal=True``, ``d_z = 0``). Each of
  ``n_starts`` starts (Fibonacci-lattice directions; evenly spaced on the
  circle when horizontal) runs ``n_steps`` steps of optax's Adam (cosine-decayed
  learning rate from ``learning_rate``) on an unnormalized ``u``, renormalized
  after each step; the gradient of ``s*`` comes from the implicit function
  theorem (:func:`push_sensitivity`), zero where no end of the bracket has an
  exact margin derivative. Every direction evaluated is a valid distance, so
  the answer is the smallest one seen. Each search is warm-started just past
  the start's previous distance (``s_init = (1 + warm) s_prev``).

  Args:
    state: a :class:`capjax.CentroidalState`, leading dims ``...``.
    n_starts, n_steps: starts per state and optimizer steps (fixed: the cost is
      ``n_starts * n_steps`` push searches per state).
    learning_rate: Adam's initial step [unit of direction, about radians].
    horizontal: restrict to horizontal pushes.
    tol, s_cap, max_steps, gravity, config: as for :func:`max_push`.

  Returns:
    A :class:`WorstPushResult` with leading dims ``...``.
  """
  dt = jnp.asarray(state.com).dtype
  return _worst_push_jit(state, gravity, jnp.asarray(learning_rate, dt), tol, s_cap, warm, n_starts, n_steps,
                         horizontal, max_steps, config)


# ---------------------------------------------------------------------------
# Study 3: where to put a hand on a wall.


@_pytree
class HandOnWall:
  """A stance of fixed contacts plus one square hand contact that slides on a wall.

  The hand's centre is ``wall_point + p[0] * t + p[1] * b`` for the parameter
  ``p`` ``(2,)`` [m] (along-wall coordinate and height), kept in the box
  ``[lower, upper]``; its normal is the wall's ``n`` (into the robot).

  Attributes:
    com: ``(3,)`` CoM position [m].
    pushes: ``(N, 3)`` the CoM velocities judged, sampled once [m/s].
    feet: :class:`capjax.Contacts` ``(K_f,)``, the fixed contacts.
    wall_point: ``(3,)`` the wall's origin [m].
    wall_axes: ``(3, 3)`` columns ``t`` (along the wall), ``b`` (up the wall)
      and ``n`` (its normal, into the robot), orthonormal, ``t x b = n``.
    lower, upper: ``(2,)`` the box of ``p`` [m].
    hand_half: ``()`` half side of the square hand [m].
    hand_mu: ``()`` friction coefficient of the hand [-].
  """

  com: jax.Array
  pushes: jax.Array
  feet: Contacts
  wall_point: jax.Array
  wall_axes: jax.Array
  lower: jax.Array
  upper: jax.Array
  hand_half: jax.Array
  hand_mu: jax.Array


def hand_on_wall(key=None, n_pushes: int = 64, *, com=(0.0, 0.0, 0.9), wall_offset: float = 0.45,
                 speed=(0.3, 1.2), spread: float = 1.0, vertical: float = 0.2, mu_feet: float = 0.5,
                 mu_hand: float = 0.7, hand_half: float = 0.05, lower=(-0.5, 0.3), upper=(0.5, 1.6),
                 dtype=None) -> HandOnWall:
  """The default scene: two flat feet, a wall on the right, pushes towards it.

  Feet: 0.2 x 0.14 m soles at ``(0, +-0.1, 0)`` (``rectangle_contacts``). The
  wall is the plane ``y = -wall_offset``, normal ``+y``; ``p = (x, z)``. The
  ``n_pushes`` CoM velocities are drawn once from ``key``: horizontal speed
  uniform in ``speed`` [m/s], heading uniform within ``+-spread`` rad of
  ``-y`` (towards the wall, where the hand helps), vertical speed uniform in
  ``+-vertical`` [m/s].
  """
  dtype = jnp.dtype(dtype or jnp.result_type(float))
  key = jax.random.PRNGKey(0) if key is None else key
  eye = jnp.eye(3, dtype=dtype)
  feet = concat_contacts(rectangle_contacts(jnp.array([0.0, 0.1, 0.0], dtype), eye, 0.1, 0.07, mu=mu_feet),
                         rectangle_contacts(jnp.array([0.0, -0.1, 0.0], dtype), eye, 0.1, 0.07, mu=mu_feet))
  k1, k2, k3 = jax.random.split(key, 3)
  heading = -jnp.pi / 2 + jax.random.uniform(k1, (n_pushes,), dtype, -spread, spread)
  v = jax.random.uniform(k2, (n_pushes,), dtype, speed[0], speed[1])
  vz = jax.random.uniform(k3, (n_pushes,), dtype, -vertical, vertical)
  pushes = jnp.stack([v * jnp.cos(heading), v * jnp.sin(heading), vz], -1)
  # t = +x, b = +z, n = +y: the wall seen from the robot (t x b = -y would point
  # into the wall, so b is the height and the hand's tangents are t and n x t).
  axes = jnp.stack([jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0]), jnp.array([0.0, 1.0, 0.0])], 1)
  return HandOnWall(com=jnp.asarray(com, dtype), pushes=pushes, feet=feet,
                    wall_point=jnp.array([0.0, -wall_offset, 0.0], dtype), wall_axes=axes.astype(dtype),
                    lower=jnp.asarray(lower, dtype), upper=jnp.asarray(upper, dtype),
                    hand_half=jnp.asarray(hand_half, dtype), hand_mu=jnp.asarray(mu_hand, dtype))


def hand_contacts(problem: HandOnWall, p) -> Contacts:
  """The feet and the hand at ``p`` ``(..., 2)`` [m], leading dims ``...``."""
  p = jnp.asarray(p, problem.com.dtype)
  t, b, n = problem.wall_axes[:, 0], problem.wall_axes[:, 1], problem.wall_axes[:, 2]
  center = problem.wall_point + p[..., :1] * t + p[..., 1:2] * b
  # Sole frame of the hand: x edge along t, normal n (rectangle_contacts' convention).
  rot = jnp.stack([t, jnp.cross(n, t), n], -1)
  hand = rectangle_contacts(center, jnp.broadcast_to(rot, p.shape[:-1] + (3, 3)), problem.hand_half,
                            problem.hand_half, problem.hand_mu)
  feet = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, p.shape[:-1] + x.shape), problem.feet)
  return concat_contacts(feet, hand)


def contact_objective(problem: HandOnWall, p, *, margin_clip: float = 10.0, gravity=_GRAVITY,
                      config: Config = Config()):
  """The mean clipped margin of the pushed states with the hand at ``p`` ``(2,)``.

  ``mean_i min(margin_i, margin_clip)``: capturable pushes count their
  deceleration reserve [m/s^2] up to ``margin_clip`` (so that an unbounded
  deceleration, margin 1000, or a huge reserve cannot dominate the mean), the
  others their negative residual speed [m/s]. The units mix, as the margin's
  do; it is a surrogate whose gradient (exact for C1, C2, C3_1 pushes) moves the
  hand towards more reserve and fewer falls.

  Returns:
    ``(objective, result)``: a scalar and the engine's :class:`capjax.Result` ``(N,)``.
  """
  contacts = hand_contacts(problem, p)
  res = capturability(problem.com, problem.pushes, contacts, None, gravity, config=config)
  return jnp.mean(jnp.minimum(res.margin, margin_clip)), res


class ContactResult(NamedTuple):
  """What :func:`optimize_contact` returns.

  Attributes:
    p: ``(2,)`` the best hand position seen [m].
    value: ``()`` the objective there.
    p0, value0: the start and its objective.
    p_last: ``(2,)`` the last iterate [m].
    capturable0, capturable: ``()`` fraction of capturable pushes at ``p0`` and ``p``.
    history_p: ``(n_steps + 1, 2)`` iterates, the start first [m].
    history_value: ``(n_steps + 1,)`` the objective at each iterate.
    converged: ``()`` bool: the last ``5`` steps moved less than ``xtol``.
    n_steps: ``()`` int32 optimizer steps.
    n_evals: ``()`` int32 state evaluations of the engine (``(n_steps + 1) N``,
      each with two forward tangents).
  """

  p: jax.Array
  value: jax.Array
  p0: jax.Array
  value0: jax.Array
  p_last: jax.Array
  capturable0: jax.Array
  capturable: jax.Array
  history_p: jax.Array
  history_value: jax.Array
  converged: jax.Array
  n_steps: jax.Array
  n_evals: jax.Array


def _value_and_jacfwd(fn, p):
  """``fn(p) -> (value, aux)`` and ``d value / d p`` by ``p.size`` forward tangents (a small parameter)."""
  value, aux = fn(p)
  eye = jnp.eye(p.shape[-1], dtype=p.dtype)
  grads = jax.vmap(lambda t: jax.jvp(lambda q: fn(q)[0], (p,), (t,))[1])(eye)
  return value, aux, jnp.where(jnp.isfinite(grads), grads, 0.0)


@functools.partial(jax.jit, static_argnames=("n_steps", "config"))
def _optimize_contact_jit(problem, p0, learning_rate, margin_clip, xtol, gravity, n_steps, config):
  fn = lambda p: contact_objective(problem, p, margin_clip=margin_clip, gravity=gravity, config=config)
  opt = optax.adam(optax.cosine_decay_schedule(learning_rate, n_steps, alpha=0.02))
  lo, hi = problem.lower, problem.upper

  def step(carry, _):
    p, opt_state = carry
    value, res, g = _value_and_jacfwd(fn, p)
    updates, opt_state = opt.update(-g, opt_state, p)  # ascent
    p_new = jnp.clip(optax.apply_updates(p, updates), lo, hi)  # projected onto the box
    return (p_new, opt_state), (p, value, jnp.mean(res.capturable.astype(value.dtype)))

  p0 = jnp.clip(p0, lo, hi)
  (p_last, _), (ps, values, capt) = jax.lax.scan(step, (p0, opt.init(p0)), None, length=n_steps)
  v_last, r_last = fn(p_last)
  ps = jnp.concatenate([ps, p_last[None]])
  values = jnp.concatenate([values, v_last[None]])
  capt = jnp.concatenate([capt, jnp.mean(r_last.capturable.astype(v_last.dtype))[None]])
  values = jnp.where(jnp.isfinite(values), values, -jnp.inf)
  j = jnp.argmax(values)
  moves = jnp.linalg.norm(jnp.diff(ps[-6:], axis=0), axis=-1)
  n = problem.pushes.shape[0]
  return ContactResult(p=ps[j], value=values[j], p0=p0, value0=values[0], p_last=p_last, capturable0=capt[0],
                       capturable=capt[j], history_p=ps, history_value=values, converged=jnp.all(moves < xtol),
                       n_steps=jnp.asarray(n_steps, jnp.int32), n_evals=jnp.asarray((n_steps + 1) * n, jnp.int32))


def optimize_contact(problem: HandOnWall, p0=None, *, n_steps: int = 60, learning_rate: float = 0.05,
                     margin_clip: float = 10.0, xtol: float = 1e-3, gravity=_GRAVITY,
                     config: Config = Config()) -> ContactResult:
  """Moves the hand on the wall with optax to maximize :func:`contact_objective`.

  Projected Adam ascent (cosine-decayed learning rate from ``learning_rate``
  [m]; the iterate is clipped to the box after each step) for ``n_steps``
  steps, the gradient by two forward tangents through the engine's exact
  margin derivatives (zero for pushes in statuses without them). The answer
  is the best iterate seen.

  Args:
    problem: a :class:`HandOnWall` (:func:`hand_on_wall` builds the default).
    p0: ``(2,)`` the start [m]; default: the box's lower-left quarter point.
    n_steps: optimizer steps (fixed).
    learning_rate: Adam's initial step [m].
    margin_clip: see :func:`contact_objective`.
    xtol: ``converged`` if the last 5 steps each moved less [m].

  Returns:
    A :class:`ContactResult`.
  """
  dt = problem.com.dtype
  if p0 is None:
    p0 = problem.lower + 0.25 * (problem.upper - problem.lower)
  return _optimize_contact_jit(problem, jnp.asarray(p0, dt), jnp.asarray(learning_rate, dt),
                               jnp.asarray(margin_clip, dt), jnp.asarray(xtol, dt), jnp.asarray(gravity, dt),
                               n_steps, config)


class GridResult(NamedTuple):
  """What :func:`grid_search_contact` returns.

  Attributes:
    p: ``(2,)`` the best grid point [m].
    value: ``()`` its objective.
    xs, zs: ``(n,)`` the grid's coordinates along the wall and up it [m].
    values: ``(n, n)`` the objective, ``values[i, j]`` at ``(xs[j], zs[i])``.
    capturable: ``(n, n)`` fraction of capturable pushes.
    n_evals: ``()`` int32 state evaluations of the engine (``n^2 N``).
  """

  p: jax.Array
  value: jax.Array
  xs: jax.Array
  zs: jax.Array
  values: jax.Array
  capturable: jax.Array
  n_evals: jax.Array


@functools.partial(jax.jit, static_argnames=("n", "config"))
def _grid_jit(problem, margin_clip, gravity, n, config):
  lo, hi = problem.lower, problem.upper
  xs = jnp.linspace(lo[0], hi[0], n)
  zs = jnp.linspace(lo[1], hi[1], n)
  P = jnp.stack(jnp.meshgrid(xs, zs), -1)  # (n, n, 2), P[i, j] = (xs[j], zs[i])

  def row(p_row):  # (n, 2): one height, all along-wall positions, all pushes at once
    contacts = hand_contacts(problem, p_row[:, None, :])  # leading dims (n, 1)
    res = capturability(problem.com, problem.pushes[None], contacts, None, gravity, config=config)
    return jnp.mean(jnp.minimum(res.margin, margin_clip), -1), jnp.mean(res.capturable.astype(res.margin.dtype), -1)

  values, capt = jax.lax.map(row, P)
  k = jnp.argmax(jnp.where(jnp.isfinite(values), values, -jnp.inf))
  return GridResult(p=P.reshape(-1, 2)[k], value=values.reshape(-1)[k], xs=xs, zs=zs, values=values,
                    capturable=capt, n_evals=jnp.asarray(n * n * problem.pushes.shape[0], jnp.int32))


def grid_search_contact(problem: HandOnWall, n: int = 21, *, margin_clip: float = 10.0, gravity=_GRAVITY,
                        config: Config = Config()) -> GridResult:
  """:func:`contact_objective` on an ``n x n`` grid of the box, without gradients: the check of :func:`optimize_contact`."""
  dt = problem.com.dtype
  return _grid_jit(problem, jnp.asarray(margin_clip, dt), jnp.asarray(gravity, dt), n, config)
