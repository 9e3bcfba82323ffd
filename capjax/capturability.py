"""Algorithms 1-2 of the paper: the walk along alpha, the static interval, the margin.

One state is judged by a single loop with a fixed cap (``Config.max_iterations``)
whose every iteration is either one simplex pivot or one event of the
algorithm (an LP became optimal / infeasible / unbounded, a linear piece was
integrated). The loop carries a ``_State`` pytree, in the manner of MJX's
solver; ``vmap`` turns it into one program for a batch, and a lane that has
finished simply idles while the others go on.

The sequence of LP "jobs" of one state:

* ``WALK_MIN``: two-phase simplex for LP (25) at ``alpha = 0``, then pieces of
  ``ddalpha_min`` integrated in closed form, the basis repaired by dual-simplex
  pivots at each breakpoint. Ends in C1, C2, or a stop at ``alpha_zv`` (C3); an
  unbounded LP means an immediate stop at ``alpha = 0``.
* ``STATIC``: after a stop, ``s_min`` then ``s_max`` (Appendix A) from one tableau
  (minimize, then flip the objective and continue). Decides C3.1 / C3.2 / C3.3.
* ``WALK_MAX`` (C3.2 only): Algorithm 2, ``ddalpha_max`` from ``alpha = 0`` towards
  ``s_min``.
* ``MARGIN`` (C3.2.1 only): the walk-min tableau saved at the stop, repaired to
  ``alpha = s_min`` by dual pivots, gives the margin ``-ddalpha_min(s_min)``.
* ``FEAS`` (zero velocity): phase 1 alone: is the CoM in static equilibrium?

All LPs are built in units where ``|g| = 1`` and with moments about the initial
CoM, so every tableau entry is O(1) and the result does not depend on where
the world origin is.
"""

from __future__ import annotations

import functools
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from capjax import cones, integrate, simplex
from capjax.types import CentroidalState, Config, Contacts, Result, Status

WALK_MIN, STATIC, WALK_MAX, MARGIN, FEAS = range(5)
PRIMAL1, PRIMAL2, DUAL = range(3)


class _Problem(NamedTuple):
  """The per-state data the loop reads (normalized units)."""

  g: jax.Array  # |g| [m/s^2]
  dalpha0: jax.Array  # initial speed [m/s]
  lp_walk: simplex.LP  # LP (25) at alpha = 0, sigma = +1
  lp_static: simplex.LP  # Appendix A, sigma = +1


class _State(NamedTuple):
  lp: simplex.LP
  lp_saved: simplex.LP  # walk-min tableau at the stop (for MARGIN)
  job: jax.Array
  mode: jax.Array
  theta: jax.Array
  sigma: jax.Array  # objective sign of the current job
  degen: jax.Array  # consecutive degenerate pivots
  alpha: jax.Array
  dalpha: jax.Array
  time: jax.Array
  alpha_zv: jax.Array
  unbounded: jax.Array
  margin_stop: jax.Array
  s_min: jax.Array
  s_max: jax.Array
  status: jax.Array
  margin: jax.Array
  alpha_end: jax.Array
  dalpha_end: jax.Array
  stop_time: jax.Array
  n_pivots: jax.Array
  n_pieces: jax.Array
  n_iter: jax.Array


def _select(pred, a, b):
  return jax.tree_util.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def _solve_one(com, com_vel, contacts: Contacts, gravity, invalid, config: Config) -> Result:
  """Judges one state (unbatched; ``capturability`` vmaps it)."""
  dt = com.dtype
  tol = config.tol(dt)
  max_alpha = jnp.asarray(config.max_alpha, dt)
  g_norm = jnp.sqrt(jnp.sum(gravity * gravity))
  g_hat = gravity / g_norm
  speed = jnp.sqrt(jnp.sum(com_vel * com_vel))
  zero_vel = speed <= config.zero_velocity_tol
  v = jnp.where(zero_vel, jnp.array([1.0, 0.0, 0.0], dt), com_vel / jnp.where(zero_vel, 1.0, speed))

  W = cones.wrench_matrix(contacts, com)
  z3 = jnp.zeros(3, dt)
  b0 = jnp.concatenate([-g_hat, z3])
  b1 = jnp.concatenate([z3, jnp.cross(g_hat, v)])
  a_walk = -jnp.concatenate([v, z3])
  lp_walk = simplex.init(W, a_walk, b0, b1, 0.0, 1.0, tol)
  lp_static = simplex.init(W, -b1, b0, jnp.zeros(6, dt), 0.0, 1.0, tol)
  lp_feas = simplex.init(W, jnp.zeros(6, dt), b0, jnp.zeros(6, dt), 0.0, 1.0, tol)
  layout = simplex.Layout(W.shape[1])

  zero = jnp.zeros((), dt)
  i0 = jnp.zeros((), jnp.int32)
  status0 = jnp.where(invalid, Status.INVALID_INPUT, 0).astype(jnp.int32)
  st = _State(
      lp=_select(zero_vel, lp_feas, lp_walk),
      lp_saved=lp_walk,
      job=jnp.where(zero_vel, FEAS, WALK_MIN).astype(jnp.int32),
      mode=jnp.asarray(PRIMAL1, jnp.int32),
      theta=zero,
      sigma=jnp.ones((), dt),
      degen=i0,
      alpha=zero,
      dalpha=jnp.where(zero_vel, 0.0, speed),
      time=zero,
      alpha_zv=zero,
      unbounded=jnp.zeros((), bool),
      margin_stop=zero,
      s_min=zero,
      s_max=zero,
      status=status0,
      margin=zero,
      alpha_end=zero,
      dalpha_end=zero,
      stop_time=zero,
      n_pivots=i0,
      n_pieces=i0,
      n_iter=i0,
  )

  def finish(s: _State, status, margin, alpha_end, dalpha_end, stop_time) -> _State:
    return s._replace(status=jnp.asarray(status, jnp.int32), margin=margin, alpha_end=alpha_end,
                      dalpha_end=dalpha_end, stop_time=stop_time)

  def start(s: _State, lp, job, mode, theta) -> _State:
    return s._replace(lp=lp, job=jnp.asarray(job, jnp.int32), mode=jnp.asarray(mode, jnp.int32),
                      theta=jnp.asarray(theta, dt), degen=i0)

  def decide_static(s: _State) -> _State:
    """C3.1 / C3.2 / C3.3 once ``s_min``, ``s_max`` are known."""
    az = s.alpha_zv
    tol_a = tol * (1.0 + jnp.abs(az))
    in_s = (s.s_min - tol_a <= az) & (az <= s.s_max + tol_a)
    ok = finish(s, jnp.where(s.unbounded, Status.UNBOUNDED_DECELERATION, Status.C3_1),
                jnp.where(s.unbounded, config.max_margin, s.margin_stop), az, zero, s.time)
    c33 = finish(s, Status.C3_3, zero, az, zero, s.time)
    lp_max = lp_walk._replace(T=lp_walk.T.at[simplex.ROW_D2].multiply(-1.0))
    c32 = start(s, lp_max, WALK_MAX, PRIMAL1, 0.0)._replace(sigma=-jnp.ones((), dt), alpha=zero, dalpha=speed,
                                                           time=zero)
    return _select(in_s, ok, _select(az > s.s_max, c33, c32))

  def to_static(s: _State, alpha_zv, margin_stop, unbounded) -> _State:
    s = s._replace(lp_saved=s.lp, alpha_zv=alpha_zv, margin_stop=margin_stop, unbounded=unbounded,
                   alpha=alpha_zv, dalpha=zero)
    return start(s, lp_static, STATIC, PRIMAL1, 0.0)._replace(sigma=jnp.ones((), dt))

  def walk_step(s: _State) -> _State:
    """Integrates the current linear piece of ddalpha_min (sigma=+1) or ddalpha_max (sigma=-1)."""
    beta_n, gamma_n = simplex.t_value(s.lp, layout)
    a0 = g_norm * (beta_n + gamma_n * s.alpha)  # ddalpha at the start of the piece [m/s^2]
    gamma = g_norm * gamma_n
    end, _ = simplex.piece_end(s.lp, layout, s.alpha, tol, max_alpha)
    is_min = s.job == WALK_MIN
    # Algorithm 1, C1: the deceleration is gone for good.
    c1_now = is_min & (gamma >= 0) & (a0 >= -tol * g_norm)
    trunc = is_min & (gamma > 0) & (a0 < 0)
    alpha_star = s.alpha - a0 / jnp.where(trunc, gamma, 1.0)
    c1_end = trunc & (alpha_star <= end)
    # Algorithm 2 aims at s_min.
    reach_s = ~is_min & (s.s_min <= end)
    end_eff = jnp.where(c1_end, alpha_star, jnp.where(reach_s, s.s_min, end))
    p = integrate.piece(s.dalpha, a0, gamma, jnp.maximum(end_eff - s.alpha, 0.0))
    alpha1 = s.alpha + p.du
    time1 = s.time + p.dt
    s1 = s._replace(n_pieces=s.n_pieces + 1)
    # Outcomes of a min-walk piece.
    c1a = finish(s1, Status.C1, -s.dalpha, s.alpha, s.dalpha, s.time)
    c1b = finish(s1, Status.C1, -p.dalpha, alpha1, p.dalpha, time1)
    stop_min = to_static(s1._replace(time=time1), alpha1, -(a0 + gamma * p.du), jnp.zeros((), bool))
    # Outcomes of a max-walk piece.
    c322 = finish(s1, Status.C3_2_2, zero, alpha1, zero, time1)
    to_margin = start(s1._replace(time=time1, alpha=s.s_min, dalpha=zero), s.lp_saved, MARGIN, DUAL, s.s_min)
    to_margin = to_margin._replace(sigma=jnp.ones((), dt))
    # Next piece: repair the basis just past the breakpoint.
    diverged = end_eff >= max_alpha  # no stop and no end: cannot happen in exact arithmetic
    nxt = s1._replace(alpha=alpha1, dalpha=p.dalpha, time=time1, theta=alpha1, mode=jnp.asarray(DUAL, jnp.int32))
    nxt = _select(diverged, finish(s1, Status.C1, -p.dalpha, alpha1, p.dalpha, time1), nxt)
    out_min = _select(c1_now, c1a, _select(p.stopped, stop_min, _select(c1_end, c1b, nxt)))
    out_max = _select(p.stopped, c322, _select(reach_s, to_margin, nxt))
    return _select(is_min, out_min, out_max)

  def on_event(s: _State, pc: simplex.Choice, dc: simplex.Choice) -> _State:
    """What the algorithm does when the simplex needs no pivot."""
    p1_done = (s.mode == PRIMAL1) & pc.done
    infeas_p1 = p1_done & (simplex.phase1_infeasibility(s.lp, layout, s.theta) > 10 * tol)
    feasible = p1_done & ~infeas_p1
    infeasible = infeas_p1 | ((s.mode == DUAL) & dc.fail) | ((s.mode == PRIMAL1) & pc.fail)
    optimal = (s.mode == PRIMAL2) & pc.done
    unbounded = (s.mode == PRIMAL2) & pc.fail
    ready = (s.mode == DUAL) & dc.done
    job = s.job
    beta_n, gamma_n = simplex.t_value(s.lp, layout)
    t_val = beta_n + gamma_n * s.theta

    # Phase 1 ended feasible.
    feas_next = _select(job == FEAS, finish(s._replace(), Status.ZERO_VELOCITY, zero, zero, zero, zero),
                        s._replace(mode=jnp.asarray(PRIMAL2, jnp.int32)))
    feas_next = _select(job == FEAS, feas_next._replace(margin=zero), feas_next)

    # Infeasible LP.
    c2 = finish(s, Status.C2, -s.dalpha, s.alpha, s.dalpha, s.time)
    inf_next = _select(
        job == STATIC,
        finish(s, Status.NO_STATIC_REGION, zero, s.alpha_zv, zero, s.time),
        _select(job == FEAS, finish(s, Status.ZERO_VELOCITY, zero, zero, zero, zero),
                _select(job == MARGIN, finish(s, Status.C3_2_1, zero, s.s_min, zero, s.time), c2)),
    )

    # Static interval: s_min, then flip the objective for s_max.
    has_t = s.lp.has_t
    flip_lp = s.lp._replace(T=s.lp.T.at[simplex.ROW_D2].multiply(-1.0))

    def static_bound(s: _State, bounded) -> _State:
      lo = s.sigma > 0
      val = jnp.where(bounded & has_t, t_val, jnp.where(lo, -max_alpha, max_alpha))
      after_min = s._replace(s_min=val, sigma=-s.sigma, lp=flip_lp, degen=i0)
      return _select(lo, after_min, decide_static(s._replace(s_max=val)))

    opt_next = _select(job == STATIC, static_bound(s, True), s._replace(mode=jnp.asarray(DUAL, jnp.int32)))
    unb_next = _select(
        job == STATIC,
        static_bound(s, False),
        _select(job == WALK_MIN, to_static(s, s.alpha, zero, jnp.ones((), bool)),
                start(s._replace(alpha=s.s_min, dalpha=zero), s.lp_saved, MARGIN, DUAL, s.s_min)._replace(
                    sigma=jnp.ones((), dt))),
    )

    margin_done = finish(s, Status.C3_2_1, -g_norm * t_val, s.s_min, zero, s.time)
    ready_next = _select(job == MARGIN, margin_done, walk_step(s))

    out = s
    out = _select(feasible, feas_next, out)
    out = _select(infeasible, inf_next, out)
    out = _select(optimal, opt_next, out)
    out = _select(unbounded, unb_next, out)
    out = _select(ready, ready_next, out)
    return out

  def body(s: _State) -> _State:
    running = s.status == 0
    bland = s.degen >= config.bland_after
    cost_row = jnp.where(s.mode == PRIMAL1, simplex.ROW_D1, simplex.ROW_D2)
    pc = simplex.primal_choice(s.lp, layout, cost_row, s.theta, bland, tol)
    dc = simplex.dual_choice(s.lp, layout, s.theta, bland, tol)
    primal = s.mode != DUAL
    found = jnp.where(primal, pc.found, dc.found)
    r = jnp.where(primal, pc.r, dc.r)
    j = jnp.where(primal, pc.j, dc.j)
    degenerate = jnp.where(primal, pc.degenerate, dc.degenerate)
    do = running & found
    pivoted = s._replace(lp=simplex.apply(s.lp, r, j, do), n_pivots=s.n_pivots + 1,
                         degen=jnp.where(degenerate, s.degen + 1, 0))
    evented = on_event(s, pc, dc)
    out = _select(do, pivoted, _select(running, evented, s))
    return out._replace(n_iter=s.n_iter + running.astype(jnp.int32))

  def cond(s: _State):
    return (s.status == 0) & (s.n_iter < config.max_iterations)

  st = jax.lax.while_loop(cond, body, st)
  timed_out = st.status == 0
  st = _select(timed_out, finish(st, Status.MAX_ITERATIONS, zero, st.alpha, st.dalpha, st.time), st)
  capturable = (st.status == Status.C3_1) | (st.status == Status.C3_2_1) | (
      st.status == Status.UNBOUNDED_DECELERATION) | ((st.status == Status.ZERO_VELOCITY) & ~st.lp.has_t & (
          simplex.phase1_infeasibility(st.lp, layout, 0.0) <= 10 * tol) & (st.job == FEAS))
  return Result(
      capturable=capturable,
      margin=st.margin,
      status=st.status,
      alpha_end=st.alpha_end,
      dalpha_end=st.dalpha_end,
      final_com=com + st.alpha_end * v,
      final_com_vel=st.dalpha_end * v,
      stop_time=st.stop_time,
      s_min=st.s_min,
      s_max=st.s_max,
      n_pivots=st.n_pivots,
      n_pieces=st.n_pieces,
  )


def _invalid(com, com_vel, contacts: Contacts, gravity):
  """Per-state INVALID_INPUT flag and the inputs with non-finite values zeroed."""
  fin = lambda x: jnp.all(jnp.isfinite(x), axis=-1)
  bad = ~(fin(com) & fin(com_vel))
  active = contacts.mask
  pts_ok = fin(contacts.points) & fin(contacts.normals) & jnp.isfinite(contacts.mu)
  bad = bad | jnp.any(active & ~pts_ok, axis=-1) | jnp.any(active & (contacts.mu <= 0), axis=-1)
  bad = bad | ~jnp.any(active, axis=-1) | ~jnp.all(jnp.isfinite(gravity))
  clean = lambda x: jnp.where(jnp.isfinite(x), x, 0.0)
  contacts = Contacts(points=clean(contacts.points), normals=clean(contacts.normals), mu=clean(contacts.mu),
                      mask=contacts.mask, tangents=None if contacts.tangents is None else clean(contacts.tangents))
  return bad, clean(com), clean(com_vel), contacts


@functools.partial(jax.jit, static_argnames=("config",))
def _capturability_flat(com, com_vel, contacts, gravity, config):
  invalid, com, com_vel, contacts = _invalid(com, com_vel, contacts, gravity)
  gravity = jnp.where(jnp.isfinite(gravity), gravity, jnp.array([0.0, 0.0, -9.81], gravity.dtype))
  solve = functools.partial(_solve_one, config=config)
  return jax.vmap(solve)(com, com_vel, contacts, gravity, invalid)


def capturability(com, com_vel=None, contacts: Optional[Contacts] = None, mass=None, gravity=(0.0, 0.0, -9.81), *,
                  config: Config = Config()) -> Result:
  """Zero-step capturability of a batch of point-mass states (Del Prete et al. 2018).

  Args:
    com: ``(..., 3)`` CoM positions [m], or a :class:`CentroidalState` (then
      ``com_vel``, ``contacts`` and ``mass`` come from it).
    com_vel: ``(..., 3)`` CoM velocities [m/s].
    contacts: :class:`Contacts` with leading dims ``...`` (or broadcastable).
    mass: ``(...)`` total mass [kg]; the verdict does not depend on it.
    gravity: ``(3,)`` or ``(..., 3)`` gravity acceleration [m/s^2].
    config: static engine settings.

  Returns:
    A :class:`Result` with leading dims ``...``. Works under ``jax.jit`` and
    ``jax.vmap``, in float32 and float64.
  """
  if isinstance(com, CentroidalState):
    state = com
    com, com_vel, contacts, mass = state.com, state.com_vel, state.contacts, state.mass
  com = jnp.asarray(com)
  if not jnp.issubdtype(com.dtype, jnp.floating):
    com = com.astype(jnp.float32)
  dt = com.dtype
  com_vel = jnp.asarray(com_vel, dt)
  gravity = jnp.asarray(gravity, dt)
  k = contacts.points.shape[-2]
  batch = jnp.broadcast_shapes(com.shape[:-1], com_vel.shape[:-1], contacts.points.shape[:-2],
                               contacts.normals.shape[:-2], contacts.mu.shape[:-1], contacts.mask.shape[:-1],
                               gravity.shape[:-1], () if mass is None else jnp.shape(mass))
  flat = int(jnp.prod(jnp.array(batch))) if batch else 1
  bc = lambda x, tail: jnp.broadcast_to(x, batch + tail).reshape((flat,) + tail)
  c = Contacts(points=bc(contacts.points.astype(dt), (k, 3)), normals=bc(contacts.normals.astype(dt), (k, 3)),
               mu=bc(contacts.mu.astype(dt), (k,)), mask=bc(contacts.mask, (k,)),
               tangents=None if contacts.tangents is None else bc(contacts.tangents.astype(dt), (k, 3)))
  res = _capturability_flat(bc(com, (3,)), bc(com_vel, (3,)), c, bc(gravity, (3,)), config)
  return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), res)
