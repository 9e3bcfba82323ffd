"""The speed margin: how far the CoM speed is from a change of the capturability label, in m/s.

The paper's margin (Sec. III-D) changes unit at the label: ``-ddalpha_min``
at the stop [m/s^2] when capturable, ``-dalpha`` where the deceleration ran
out [m/s] when not. :func:`speed_margin` gives one unit on both sides: with
``d = v / |v|`` the direction of the CoM velocity ``v``, it is the signed
change ``m`` of the speed along ``d`` to the nearest label change found,

- ``m >= 0`` (capturable at ``v``): the CoM is capturable at ``(|v| + m) d``
  and not just above it, so it could move ``m`` m/s faster along ``d``;
- ``m < 0`` (not capturable): ``(|v| + m) d`` is the largest capturable speed
  found below ``|v|``: the CoM must slow by ``|m|`` m/s to be capturable.

Same sign as :func:`capjax.capturability`'s label on every state with
``|v| > Config.zero_velocity_tol`` (``capturable`` <=> ``margin >= 0``).

**The search.** Let ``f(s)`` be the engine's margin at the velocity
``(|v| + s) d`` (at ``v`` itself for ``s = 0``). The engine runs at ``s = 0``;
the capturable end ``lo`` (``f`` capturable) and the other end ``hi`` of a
bracket are then found by Newton steps on ``g = f |f|`` from the known end
(``g`` is smooth on each side of a C3_1 / C1 crossing, where ``f`` itself goes
like a square root: :mod:`capjax._push_search` explains why), or by steps of 0.25,
0.5, 1, ... m/s where no slope is known, bounded by ``s_cap`` above and by the
zero velocity (``s = -|v|``) below. Inside the bracket, Newton's zero from the
end that moved last, nudged ``tol / 4`` across (so that a converged model
closes the bracket from the far side in one more evaluation), else from the
other end, else (and whenever the bracket did not halve in two iterations) a
bisection, until ``hi - lo <= tol``; the answer is ``lo``. Slopes are exact
(``jax.jvp`` of the engine) for the statuses with margin derivatives (C1, C2,
C3_1), else the secant through the previous point of the same side and status.
``f`` need not be monotone in the speed: the answer is a label change inside
the bracket, not necessarily the nearest one to ``|v|``. The last running
states continue as compact sub-batches (an eighth of the lanes at a time), so
a batch pays little for its slowest states.

**Edge cases** (``status``, :class:`SpeedMarginStatus`):

- no capturable speed in ``[0, |v|]`` along ``d`` (e.g. a CoM out of static
  equilibrium that no slower motion along ``d`` saves; the search reached the
  zero velocity and it was not capturable): ``m = -|v|``,
  ``NOT_CAPTURABLE_ALONG_D``;
- capturable up to ``|v| + s_cap``: ``m = s_cap`` (a lower bound), ``AT_CAP``;
- ``|v| <= Config.zero_velocity_tol``: the direction is undefined; ``m = 0``,
  ``capturable`` is the engine's ZERO_VELOCITY label (static equilibrium),
  ``ZERO_VELOCITY``;
- the engine's INVALID_INPUT (non-finite input, ...): ``m = 0``,
  ``capturable = False``, ``INVALID_INPUT``; its NO_CONTACT (airborne): ``m = 0``,
  ``capturable = False``, ``NO_CONTACT``;
- the step cap: ``m`` is the capturable end found (``-|v|`` if none), ``MAX_STEPS``.

Every output is finite.

**Derivatives** (``jax.custom_jvp``, so ``jax.jvp``, ``jax.grad`` and
``jax.jacfwd`` work). At the label change ``F(u*, x) = 0``, with ``F(u, x)``
the engine's margin at velocity ``u d(v)`` and ``x`` every input (CoM, CoM
velocity through ``d``, contacts, mass, gravity), the implicit function theorem
gives ``du* = -(dF/dx . dx) / (dF/du)`` and ``dm = du* - d . dv``. ``F`` is
taken at the ``hi`` end where its status is C1 or C2 (exact derivatives, and a
margin that vanishes at the crossing), else at the ``lo`` end where it is C3_1
(the ratio is the same for ``f`` and ``g``, and holds to ``O(tol)`` at an end of
the bracket). Where no end qualifies, or ``|dF/du|`` is about 0, the tangent
is 0 and ``differentiable`` is False. ``NOT_CAPTURABLE_ALONG_D`` has the exact
``dm = -d . dv``; the other statuses have zero tangents.

Cost: the engine's evaluations per state are counted in ``n_evaluations``
(the one at ``v`` included); each is a ``jax.jvp`` of :func:`capjax.capturability`
(``docs/benchmarks.md`` gives the measured mean and states/s).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from capjax.capturability import capturability
from capjax.types import CentroidalState, Config, Contacts, Status

#: The first bracketing step where no Newton model is usable [m/s]; it doubles at every such step.
_STEP0 = 0.25
#: Bracketing steps that may come from a Newton model before only doubling steps are taken.
_NEWTON_BRACKETING = 4
#: The largest ratio of two successive Newton steps from one end that is extrapolated (see :func:`_query`).
_MAX_RATIO = 0.8
#: The longest first bracketing step from a Newton model [m/s]; it doubles with every such step.
_NEWTON_REACH = 1.0
#: Compaction of the last running states: each stage keeps 1 / _COMPACT of the lanes, down to _MIN_COMPACT.
_COMPACT = 8
_MIN_COMPACT = 32




class SpeedMarginStatus(enum.IntEnum):
  """How the search of :func:`speed_margin` ended for one state (``SpeedMargin.status``)."""

  #: The bracket closed to ``tol``: capturable at ``(|v| + margin) d``, not within ``tol`` above it.
  CONVERGED = 0
  #: Still capturable at ``(|v| + s_cap) d``: ``margin = s_cap``, a lower bound.
  AT_CAP = 1
  #: Not capturable at any speed in ``[0, |v|]`` that the search tried, the zero velocity included:
  #: ``margin = -|v|``.
  NOT_CAPTURABLE_ALONG_D = 2
  #: ``|v| <= Config.zero_velocity_tol``: no direction; ``margin = 0``, ``capturable`` = static equilibrium.
  ZERO_VELOCITY = 3
  #: The engine said INVALID_INPUT: ``margin = 0``, ``capturable = False``.
  INVALID_INPUT = 4
  #: ``max_steps`` iterations were not enough: ``margin`` is the capturable end found (``-|v|`` if none).
  MAX_STEPS = 5
  #: The engine said NO_CONTACT (airborne: no speed is capturable): ``margin = 0``, ``capturable = False``.
  NO_CONTACT = 6


class SpeedMargin(NamedTuple):
  """What :func:`speed_margin` returns (leading dims ``...``).

  Attributes:
    margin: ``(...)`` the speed margin [m/s]: ``>= 0`` capturable, ``< 0`` not (see the module docstring).
    capturable: ``(...)`` bool, the engine's label at ``v`` (:func:`capjax.capturability`).
    status: ``(...)`` int32 :class:`SpeedMarginStatus`.
    n_evaluations: ``(...)`` int32 calls of the engine for this state (the one at ``v`` included).
    differentiable: ``(...)`` bool: the margin's tangent is the exact one (implicit function theorem, or
      ``-d . dv`` for ``NOT_CAPTURABLE_ALONG_D``); where False it is 0.
  """

  margin: jax.Array
  capturable: jax.Array
  status: jax.Array
  n_evaluations: jax.Array
  differentiable: jax.Array


@dataclasses.dataclass(frozen=True)
class _Opts:
  """The search's static settings (hashable: a jit static argument)."""

  config: Config
  tol: float
  s_cap: float
  max_steps: int
  compact: bool


class _Inputs(NamedTuple):
  """Per-state constants of a search, flat ``(B, ...)``."""

  com: jax.Array
  v: jax.Array
  d: jax.Array
  u0: jax.Array
  contacts: Contacts
  mass: jax.Array
  gravity: jax.Array


class _Carry(NamedTuple):
  """Per-state carry of the search ``(B,)``: the bracket ``[lo, hi]`` in offsets ``s`` from ``|v|`` [m/s]."""

  lo: jax.Array
  hi: jax.Array
  has_lo: jax.Array
  has_hi: jax.Array
  g_lo: jax.Array  # g = f |f| at lo and its slope along s (0: none)
  dg_lo: jax.Array
  g_hi: jax.Array
  dg_hi: jax.Array
  st_lo: jax.Array  # engine status at lo / hi
  st_hi: jax.Array
  fs_lo: jax.Array  # exact d f / d s at lo / hi (0 where the status has no margin derivative)
  fs_hi: jax.Array
  p_lo: jax.Array  # the Newton step that moved lo / hi there (inf: not a Newton step of that end)
  p_hi: jax.Array
  cap0: jax.Array  # the label at s = 0
  k_newton: jax.Array  # bracketing steps taken from a Newton model / by doubling
  k_double: jax.Array
  last_up: jax.Array  # the last evaluation moved lo
  w1: jax.Array  # bracket width at the previous / the one before refinement iteration
  w2: jax.Array
  done: jax.Array
  status: jax.Array
  n_evals: jax.Array


def _engine(inp: _Inputs, vel, config: Config):
  return capturability(inp.com, vel, inp.contacts, inp.mass, inp.gravity, config=config)


def _velocity(inp: _Inputs, s):
  """The CoM velocity at offset ``s`` ``(B,)``: ``v`` itself at 0, ``(|v| + s) d`` elsewhere (0 at ``s = -|v|``)."""
  u = jnp.maximum(inp.u0 + s, 0.0)
  return jnp.where((s == 0)[:, None], inp.v, u[:, None] * inp.d)


def _query(c: _Carry, inp: _Inputs, tol, s_cap):
  """The offset each state evaluates next; whether it is a Newton / doubling bracketing step; the model used."""
  def newton(s, g, dg, has, p_prev, toward):
    ok = has & jnp.isfinite(g) & jnp.isfinite(dg) & (dg < 0) & (g != 0)
    p = jnp.abs(g / jnp.where(ok, dg, -1.0))
    # Newton on g converges linearly with ratio 1/2 where f is linear in s (g quadratic): where the
    # previous step from this end landed on the same side, the steps are extrapolated as a geometric
    # series of their ratio rho (Aitken), p / (1 - rho), for rho up to _MAX_RATIO.
    rho = jnp.where(jnp.isfinite(p_prev) & (p_prev > 0), p / jnp.where(p_prev > 0, p_prev, 1.0), 0.0)
    rho = jnp.where(rho <= _MAX_RATIO, rho, 0.0)
    p = p / (1.0 - rho)
    return s + toward * (p + tol / 4), p, ok

  r_lo, p_lo, ok_lo = newton(c.lo, c.g_lo, c.dg_lo, c.has_lo, c.p_lo, 1.0)
  r_hi, p_hi, ok_hi = newton(c.hi, c.g_hi, c.dg_hi, c.has_hi, c.p_hi, -1.0)
  both = c.has_lo & c.has_hi
  # Bracketing from the one known end, bounded by the cap above and the zero velocity below.
  use_nb = jnp.where(c.has_lo, ok_lo, ok_hi) & (c.k_newton < _NEWTON_BRACKETING)
  grow = _STEP0 * jnp.power(2.0, c.k_double.astype(c.lo.dtype))
  # A Newton step may be at most 1, 2, 4, ... m/s (a model far from its zero can predict one far off).
  reach = _NEWTON_REACH * jnp.power(2.0, c.k_newton.astype(c.lo.dtype))
  q_nb = jnp.where(c.has_lo, jnp.minimum(r_lo, c.lo + reach), jnp.maximum(r_hi, c.hi - reach))
  q_b = jnp.where(use_nb, q_nb, jnp.where(c.has_lo, c.lo + grow, c.hi - grow))
  q_b = jnp.where(c.has_lo, jnp.clip(q_b, c.lo, s_cap), jnp.clip(q_b, -inp.u0, c.hi))
  # Refinement: Newton from the end that moved last, else the other, else bisection; the bracket must
  # halve within two iterations.
  in_lo = ok_lo & (r_lo > c.lo) & (r_lo < c.hi)
  in_hi = ok_hi & (r_hi > c.lo) & (r_hi < c.hi)
  use_lo = in_lo & (c.last_up | ~in_hi)
  use_hi = in_hi & ~use_lo
  guard = (c.hi - c.lo) <= 0.5 * c.w2
  q_r = jnp.where(guard & use_lo, r_lo, jnp.where(guard & use_hi, r_hi, 0.5 * (c.lo + c.hi)))
  first = c.n_evals == 0
  q = jnp.where(first, 0.0, jnp.where(both, q_r, q_b))
  bracketing = ~first & ~both
  from_lo = jnp.where(both, guard & use_lo, bracketing & use_nb & c.has_lo)
  from_hi = jnp.where(both, guard & use_hi, bracketing & use_nb & ~c.has_lo)
  step = jnp.where(from_lo, p_lo, jnp.where(from_hi, p_hi, jnp.inf))
  return q, bracketing & use_nb, bracketing & ~use_nb, from_lo, from_hi, step


def _body(c: _Carry, inp: _Inputs, opts: _Opts) -> _Carry:
  """One engine evaluation (a ``jax.jvp`` along ``d``) per running state."""
  dt = c.lo.dtype
  tol, s_cap = jnp.asarray(opts.tol, dt), jnp.asarray(opts.s_cap, dt)
  q, by_newton, by_doubling, from_lo, from_hi, step = _query(c, inp, tol, s_cap)
  r, t = jax.jvp(lambda vel: _engine(inp, vel, opts.config), (_velocity(inp, q),), (inp.d,))
  m = r.margin
  exact = (r.status == Status.C1) | (r.status == Status.C2) | (r.status == Status.C3_1)
  fs = jnp.where(exact & jnp.isfinite(t.margin), t.margin, 0.0)
  g = m * jnp.abs(m)
  cap = r.capturable
  # Without margin derivatives: the secant through the previous point of the same side and status.
  s_old, has_old = jnp.where(cap, c.lo, c.hi), jnp.where(cap, c.has_lo, c.has_hi)
  g_old, st_old = jnp.where(cap, c.g_lo, c.g_hi), jnp.where(cap, c.st_lo, c.st_hi)
  same = has_old & (r.status == st_old) & (q != s_old)
  secant = (g - g_old) / jnp.where(same, q - s_old, 1.0)
  dg = jnp.where(exact, 2 * jnp.abs(m) * fs, jnp.where(same, secant, 0.0))
  dg = jnp.where(jnp.isfinite(dg), dg, 0.0)

  live = ~c.done
  first = live & (c.n_evals == 0)
  up, down = live & cap, live & ~cap
  both_before = c.has_lo & c.has_hi
  lo, hi = jnp.where(up, q, c.lo), jnp.where(down, q, c.hi)
  has_lo, has_hi = c.has_lo | up, c.has_hi | down
  upv = lambda new, old: jnp.where(up, new, old)
  dnv = lambda new, old: jnp.where(down, new, old)

  zero_v = first & (r.status == Status.ZERO_VELOCITY)
  bad_input = first & (r.status == Status.INVALID_INPUT)
  airborne = first & (r.status == Status.NO_CONTACT)
  invalid = bad_input | airborne
  at_cap = up & ~c.has_hi & (q >= s_cap) & ~first
  none = down & ~c.has_lo & (q <= -inp.u0) & ~first
  width_tol = jnp.maximum(tol, 4 * jnp.finfo(dt).eps * jnp.abs(inp.u0 + hi))
  conv = live & has_lo & has_hi & (hi - lo <= width_tol) & ~zero_v & ~invalid
  status = c.status
  for flag, code in ((conv, SpeedMarginStatus.CONVERGED), (none, SpeedMarginStatus.NOT_CAPTURABLE_ALONG_D),
                     (at_cap, SpeedMarginStatus.AT_CAP), (bad_input, SpeedMarginStatus.INVALID_INPUT),
                     (airborne, SpeedMarginStatus.NO_CONTACT),
                     (zero_v, SpeedMarginStatus.ZERO_VELOCITY)):
    status = jnp.where(flag, code, status)
  refine = live & both_before
  return _Carry(
      lo=lo, hi=hi, has_lo=has_lo, has_hi=has_hi, g_lo=upv(g, c.g_lo), dg_lo=upv(dg, c.dg_lo),
      g_hi=dnv(g, c.g_hi), dg_hi=dnv(dg, c.dg_hi), st_lo=upv(r.status, c.st_lo), st_hi=dnv(r.status, c.st_hi),
      fs_lo=upv(fs, c.fs_lo), fs_hi=dnv(fs, c.fs_hi),
      # An end moved by its own Newton step remembers the step (for the next one's ratio).
      p_lo=upv(jnp.where(from_lo, step, jnp.inf), c.p_lo), p_hi=dnv(jnp.where(from_hi, step, jnp.inf), c.p_hi),
      cap0=jnp.where(first, cap, c.cap0),
      k_newton=c.k_newton + (live & by_newton).astype(jnp.int32),
      k_double=c.k_double + (live & by_doubling).astype(jnp.int32), last_up=jnp.where(live, up, c.last_up),
      w1=jnp.where(refine, c.hi - c.lo, c.w1), w2=jnp.where(refine, c.w1, c.w2),
      done=c.done | zero_v | invalid | at_cap | none | conv, status=status.astype(jnp.int32),
      n_evals=c.n_evals + live.astype(jnp.int32))


def _iterate(carry: _Carry, inp: _Inputs, opts: _Opts) -> _Carry:
  """Runs :func:`_body` until every state is done (or the step cap), the last running ones as compact sub-batches."""
  B = carry.lo.shape[0]
  sizes = [B]
  while opts.compact and sizes[-1] // _COMPACT >= _MIN_COMPACT:
    sizes.append(sizes[-1] // _COMPACT)

  def run(c, it, x, stop_at):
    cond = lambda y: (jnp.sum(~y[0].done) > stop_at) & (y[1] < opts.max_steps)
    return jax.lax.while_loop(cond, lambda y: (_body(y[0], x, opts), y[1] + 1), (c, it))

  def stage(c, it, x, level):
    if level + 1 == len(sizes):
      return run(c, it, x, 0)
    size = sizes[level + 1]
    c, it = run(c, it, x, size)
    n = c.lo.shape[0]
    idx = jnp.nonzero(~c.done, size=size, fill_value=n)[0]
    pick = lambda y: y[jnp.minimum(idx, n - 1)]
    sub = jax.tree_util.tree_map(pick, c)
    sub = sub._replace(done=sub.done | (idx >= n))  # padding lanes idle
    sub, it = stage(sub, it, jax.tree_util.tree_map(pick, x), level + 1)
    return jax.tree_util.tree_map(lambda y, z: y.at[idx].set(z, mode="drop"), c, sub), it

  return stage(carry, jnp.zeros((), jnp.int32), inp, 0)[0]


def _inputs(com, com_vel, contacts, mass, gravity) -> _Inputs:
  u0 = jnp.linalg.norm(jnp.where(jnp.isfinite(com_vel), com_vel, 0.0), axis=-1)
  d = com_vel / jnp.where(u0 > 0, u0, 1.0)[:, None]
  d = jnp.where(jnp.isfinite(d) & (u0 > 0)[:, None], d, 0.0)
  return _Inputs(com=com, v=com_vel, d=d, u0=u0, contacts=contacts, mass=mass, gravity=gravity)


def _end(c: _Carry, dt):
  """Which end of the bracket the derivative is taken at: ``(s_end, fs_end, ok)``."""
  usable = lambda fs: jnp.isfinite(fs) & (fs < -1e3 * jnp.finfo(dt).eps)
  use_hi = ((c.st_hi == Status.C1) | (c.st_hi == Status.C2)) & usable(c.fs_hi)
  use_lo = ~use_hi & (c.st_lo == Status.C3_1) & usable(c.fs_lo)
  ok = (c.status == SpeedMarginStatus.CONVERGED) & (use_hi | use_lo)
  return jnp.where(use_hi, c.hi, c.lo), jnp.where(use_hi, c.fs_hi, c.fs_lo), ok


def _search(com, com_vel, contacts, mass, gravity, opts: _Opts):
  """The search on a flat batch ``(B,)``: ``(SpeedMargin, carry, inputs)``."""
  dt = com.dtype
  B = com.shape[0]
  inp = _inputs(com, com_vel, contacts, mass, gravity)
  zero, i0, f0 = jnp.zeros(B, dt), jnp.zeros(B, jnp.int32), jnp.zeros(B, bool)
  carry = _Carry(lo=zero, hi=zero, has_lo=f0, has_hi=f0, g_lo=zero, dg_lo=zero, g_hi=zero, dg_hi=zero, st_lo=i0,
                 st_hi=i0, fs_lo=zero, fs_hi=zero, p_lo=zero + jnp.inf,
                 p_hi=zero + jnp.inf, cap0=f0, k_newton=i0, k_double=i0, last_up=f0,
                 w1=zero + jnp.inf, w2=zero + jnp.inf, done=f0,
                 status=jnp.full(B, SpeedMarginStatus.MAX_STEPS, jnp.int32), n_evals=i0)
  c = _iterate(carry, inp, opts)
  st = c.status
  margin = jnp.where(st == SpeedMarginStatus.CONVERGED, c.lo, 0.0)
  margin = jnp.where(st == SpeedMarginStatus.AT_CAP, jnp.asarray(opts.s_cap, dt), margin)
  margin = jnp.where(st == SpeedMarginStatus.NOT_CAPTURABLE_ALONG_D, -inp.u0, margin)
  margin = jnp.where(st == SpeedMarginStatus.MAX_STEPS, jnp.where(c.has_lo, c.lo, -inp.u0), margin)
  margin = jnp.where(jnp.isfinite(margin), margin, 0.0)
  capturable = c.cap0 & (st != SpeedMarginStatus.INVALID_INPUT) & (st != SpeedMarginStatus.NO_CONTACT)
  _, _, ok = _end(c, dt)
  differentiable = ok | (st == SpeedMarginStatus.NOT_CAPTURABLE_ALONG_D)
  out = SpeedMargin(margin=margin, capturable=capturable, status=st, n_evaluations=c.n_evals,
                    differentiable=differentiable)
  return out, c, inp


@functools.partial(jax.custom_jvp, nondiff_argnums=(5,))
def _speed_margin_flat(com, com_vel, contacts, mass, gravity, opts: _Opts) -> SpeedMargin:
  return _search(com, com_vel, contacts, mass, gravity, opts)[0]


@_speed_margin_flat.defjvp
def _speed_margin_flat_jvp(opts: _Opts, primals, tangents):
  com, com_vel, contacts, mass, gravity = primals
  dcom, dvel, dcontacts, dmass, dgravity = tangents
  out, c, inp = _search(*primals, opts)
  dt = com.dtype
  s_end, fs_end, ok = _end(c, dt)
  u_end = jax.lax.stop_gradient(jnp.maximum(inp.u0 + s_end, 0.0))

  def margin_at_end(com, com_vel, contacts, mass, gravity):
    # F(u_end, x): the speed held, the direction d(v) = v / |v| free.
    u = jnp.linalg.norm(com_vel, axis=-1)
    d = com_vel / jnp.where(u > 0, u, 1.0)[:, None]
    return capturability(com, u_end[:, None] * d, contacts, mass, gravity, config=opts.config).margin

  dF = jax.jvp(margin_at_end, primals, tangents)[1]
  d = jax.lax.stop_gradient(inp.d)
  d_speed = jnp.sum(d * dvel, -1)  # d|v| = d . dv
  # Linear in the tangents (reverse mode transposes this): every selection is on primal values only.
  du = -dF / jnp.where(ok, fs_end, -1.0)
  dm = jnp.where(ok, du - d_speed, 0.0)
  dm = jnp.where(out.status == SpeedMarginStatus.NOT_CAPTURABLE_ALONG_D, -d_speed, dm)
  zeros = lambda x: np.zeros(x.shape, jax.dtypes.float0)
  return out, SpeedMargin(margin=dm, capturable=zeros(out.capturable), status=zeros(out.status),
                          n_evaluations=zeros(out.n_evaluations), differentiable=zeros(out.differentiable))


@functools.partial(jax.jit, static_argnames=("opts",))
def _speed_margin_jit(com, com_vel, contacts: Contacts, mass, gravity, opts: _Opts) -> SpeedMargin:
  shapes = [com.shape[:-1], com_vel.shape[:-1], contacts.points.shape[:-2], contacts.normals.shape[:-2],
            contacts.mu.shape[:-1], contacts.mask.shape[:-1], mass.shape, gravity.shape[:-1]]
  if contacts.tangents is not None:
    shapes.append(contacts.tangents.shape[:-2])
  batch = tuple(jnp.broadcast_shapes(*shapes))
  n = math.prod(batch)
  k = contacts.points.shape[-2]

  def flat(x, tail):
    return jnp.broadcast_to(x, batch + tail).reshape((n,) + tail)

  c = Contacts(points=flat(contacts.points, (k, 3)), normals=flat(contacts.normals, (k, 3)),
               mu=flat(contacts.mu, (k,)), mask=flat(contacts.mask, (k,)),
               tangents=None if contacts.tangents is None else flat(contacts.tangents, (k, 3)))
  if n == 0:
    empty = lambda dtype: jnp.zeros(batch, dtype)
    return SpeedMargin(margin=empty(com.dtype), capturable=empty(bool), status=empty(jnp.int32),
                       n_evaluations=empty(jnp.int32), differentiable=empty(bool))
  out = _speed_margin_flat(flat(com, (3,)), flat(com_vel, (3,)), c, flat(mass, ()), flat(gravity, (3,)), opts)
  return jax.tree_util.tree_map(lambda x: x.reshape(batch), out)


def default_tol(dtype) -> float:
  """The default bracket width of :func:`speed_margin` [m/s]: 1e-6 in float64, 1e-4 in float32."""
  return 1e-6 if jnp.dtype(dtype) == jnp.float64 else 1e-4


def speed_margin(com, com_vel=None, contacts: Optional[Contacts] = None, mass=None, gravity=(0.0, 0.0, -9.81), *,
                 config: Config = Config(), tol: Optional[float] = None, s_cap: float = 20.0, max_steps: int = 60,
                 compact: bool = True) -> SpeedMargin:
  """The speed margin of a batch of point-mass states: signed m/s along ``v / |v|`` to a label change.

  See the module docstring for the definition, the search, the edge cases and
  the derivatives.

  Args:
    com: ``(..., 3)`` CoM positions [m], or a :class:`CentroidalState` (then
      ``com_vel``, ``contacts`` and ``mass`` come from it).
    com_vel: ``(..., 3)`` CoM velocities [m/s].
    contacts: :class:`Contacts` with leading dims ``...`` (or broadcastable).
    mass: ``(...)`` total mass [kg] (required with ``Config.angular_momentum_rate_max``).
    gravity: ``(3,)`` or ``(..., 3)`` gravity acceleration [m/s^2].
    config: the engine's settings.
    tol: bracket width at which the search stops [m/s]; default :func:`default_tol`.
    s_cap: the largest positive margin searched [m/s].
    max_steps: cap on the search's iterations (each one engine evaluation per running state).
    compact: continue the last running states as compact sub-batches (faster on large batches; one more
      compilation of the engine per sub-batch size).

  Returns:
    A :class:`SpeedMargin` with leading dims ``...``. Works under ``jax.jit``,
    ``jax.vmap`` and ``jax.grad``, in float32 and float64.
  """
  if isinstance(com, CentroidalState):
    state = com
    com, com_vel, contacts, mass = state.com, state.com_vel, state.contacts, state.mass
  if com_vel is None or contacts is None:
    raise TypeError("speed_margin needs com, com_vel and contacts (or one CentroidalState)")
  if config.angular_momentum_rate_max > 0 and mass is None:
    raise ValueError("Config.angular_momentum_rate_max (a flywheel) needs the mass: the bound is in N m")
  dt = jnp.asarray(com).dtype
  if not jnp.issubdtype(dt, jnp.floating):
    dt = jnp.dtype(jnp.result_type(float))
  cast = lambda x: jnp.asarray(x, dt)
  contacts = Contacts(points=cast(contacts.points), normals=cast(contacts.normals), mu=cast(contacts.mu),
                      mask=jnp.asarray(contacts.mask, bool),
                      tangents=None if contacts.tangents is None else cast(contacts.tangents))
  mass = jnp.ones((), dt) if mass is None else cast(mass)
  tol = default_tol(dt) if tol is None else float(tol)
  if not (tol > 0 and s_cap > 0 and max_steps >= 1):
    raise ValueError(f"tol and s_cap must be > 0 and max_steps >= 1, got {tol}, {s_cap}, {max_steps}")
  opts = _Opts(config=config, tol=tol, s_cap=float(s_cap), max_steps=int(max_steps), compact=bool(compact))
  return _speed_margin_jit(cast(com), cast(com_vel), contacts, mass, cast(gravity), opts)
