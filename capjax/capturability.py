"""Zero-step capturability of a batch of states: the public function and its pipeline.

A batch is judged in up to five stages, each a capped per-state loop over a
chunk of states (:mod:`capjax._loop`), skipped where no state needs it:

1. **Walk** (Algorithm 1, :mod:`capjax.walk`): the pieces of ``ddalpha_min``
   along the initial velocity, until C1, C2 or a stop at ``alpha_zv`` (C3).
2. **Static interval** (Appendix A, :mod:`capjax.static`): ``[s_min, s_max]``
   after a stop (and static equilibrium at zero velocity): C3.1, C3.2, C3.3.
3. **Walk back** (Algorithm 2, C3.2 only): ``ddalpha_max`` up to ``s_min``.
4. **Margin** (C3.2.1 only): stage 1's tableau repaired to ``s_min``.
5. **Reversals** (C3.3 only, the paper's suggestion, :mod:`capjax.reversal`).

Then :mod:`capjax.verdict` reads Fig. 3's decision tree from the stages'
outcomes, and :mod:`capjax.replay` attaches the derivatives of the ends and
the margin by replaying the discrete path the loops took.

All LPs are built in units where ``|g| = 1`` and with moments about the initial
CoM, so every tableau entry is O(1) and the result does not depend on where
the world origin is.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp

from capjax import _loop, replay, simplex, verdict
from capjax._chunks import map_chunks
from capjax._inputs import checked
from capjax._inputs import invalid as _invalid
from capjax._stage import Ctx, batched_init
from capjax.execution import Execution
from capjax.reversal import restarts
from capjax.static import static_interval
from capjax.types import Config, Contacts, Result, Status
from capjax.walk import End, main_walk, margin_at, walk_back, walk_lp_data, without_flywheel

def capturability(com, com_vel=None, contacts: Optional[Contacts] = None, mass=None, gravity=(0.0, 0.0, -9.81), *,
                  config: Config = Config(), execution: Execution = Execution()) -> Result:
  """Zero-step capturability of a batch of point-mass states (Del Prete et al. 2018).

  Args:
    com: ``(..., 3)`` CoM positions [m], or a :class:`CentroidalState` (then
      ``com_vel``, ``contacts`` and ``mass`` come from it).
    com_vel: ``(..., 3)`` CoM velocities [m/s].
    contacts: :class:`Contacts` with leading dims ``...`` (or broadcastable).
    mass: ``(...)`` total mass [kg]; the verdict does not depend on it, except
      with ``Config.angular_momentum_rate_max`` (then it is required).
    gravity: ``(3,)`` or ``(..., 3)`` gravity acceleration [m/s^2].
    config: the algorithm's settings (what changes the answer).
    execution: how it runs (chunks, compaction, kernels: speed and memory only).

  Returns:
    A :class:`Result` with leading dims ``...``. Works under ``jax.jit`` and
    ``jax.vmap``, in float32 and float64.
  """
  config, execution = config.split(execution)
  args, batch, dt = checked(com, com_vel, contacts, mass, gravity, config, execution)
  flat = _flatten(*args, batch=batch, dtype=dt)
  judge = functools.partial(_capturability_flat, config=config, execution=execution)
  if math.prod(batch) == 0:
    # An empty batch: an empty result of the right shapes (the engine's reshapes need a state).
    one = lambda x: jnp.zeros((1,) + x.shape[1:], x.dtype)
    shapes = jax.eval_shape(judge, *jax.tree_util.tree_map(one, flat))
    return jax.tree_util.tree_map(lambda x: jnp.zeros(batch + x.shape[1:], x.dtype), shapes)
  # The engine's program sees the flat batch alone: inputs of other leading dims or broadcasts (one stance,
  # many velocities) of the same number of states reuse it.
  return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), judge(*flat))


def _checked(com, com_vel, contacts, mass, gravity, config: Config, execution: Optional[Execution] = None):
  """:func:`capjax._inputs.checked` of ``config`` split from its execution aliases (and ``execution``)."""
  config, execution = config.split(execution)
  return checked(com, com_vel, contacts, mass, gravity, config, execution)


@functools.partial(jax.jit, static_argnames=("batch", "dtype"))
def _flatten(com, com_vel, contacts: Contacts, gravity, mass, batch, dtype):
  """The inputs cast to ``dtype``, broadcast to ``batch`` and flattened: ``(B, 3)``, ``(B, 3)``, ``Contacts``
  with ``(B, K, ...)`` leaves, ``(B, 3)``, ``(B,)``, with ``B = prod(batch)``."""
  cast = lambda x: x.astype(dtype)
  flat = math.prod(batch)
  k = contacts.points.shape[-2]
  bc = lambda x, tail: jnp.broadcast_to(x, batch + tail).reshape((flat,) + tail)
  c = Contacts(points=bc(cast(contacts.points), (k, 3)), normals=bc(cast(contacts.normals), (k, 3)),
               mu=bc(cast(contacts.mu), (k,)), mask=bc(contacts.mask.astype(bool), (k,)),
               tangents=None if contacts.tangents is None else bc(cast(contacts.tangents), (k, 3)))
  return bc(cast(com), (3,)), bc(cast(com_vel), (3,)), c, bc(cast(gravity), (3,)), bc(cast(mass), ())


@functools.partial(jax.jit, static_argnames=("config", "execution"))
def _capturability_flat(com, com_vel, contacts, gravity, mass, config, execution=Execution()):
  """Validates a flat batch ``(B, ...)`` and judges it chunk by chunk (``execution.chunk``)."""
  bad, no_contact, com, com_vel, contacts, gravity = _invalid(com, com_vel, contacts, gravity)
  # The verdict does not depend on the mass, but a non-positive one is a bug upstream.
  bad = bad | ~(jnp.isfinite(mass) & (mass > 0))
  skip = bad | no_contact  # states no stage runs for
  mass = jnp.where(skip, 1.0, mass)  # the flywheel's bound divides by it
  gravity = jnp.where(jnp.isfinite(gravity), gravity, jnp.array([0.0, 0.0, -9.81], gravity.dtype))
  n, chunk = com.shape[0], execution.chunk(com.dtype, contacts.points.shape[-2], flywheel=config.flywheel)
  solve = functools.partial(_solve_batch, config=config, execution=execution,
                            compact=execution.compact_sizes(min(n, chunk), n))
  return map_chunks(solve, (com, com_vel, contacts, gravity, mass, bad, no_contact), chunk)


class _Line(NamedTuple):
  """The line of motion and LP (25)'s data of a flat batch, with derivatives (``*_d``) and without."""

  g_norm: jax.Array  # (B,) |g| [m/s^2]
  g_hat: jax.Array  # (B, 3) g / |g|
  speed: jax.Array  # (B,) |com_vel| [m/s]
  zero_vel: jax.Array  # (B,) speed <= Config.zero_velocity_tol
  v: jax.Array  # (B, 3) unit direction of motion (e_x at zero velocity)
  flywheel: Optional[jax.Array]  # (B,) the flywheel's bound over m |g| [m], or None
  data_d: tuple  # walk_lp_data's (W, a, b0, b1), (B, m, n), (B, m) x 3
  W_static_d: jax.Array  # (B, m, n) W without the flywheel's rates


def _line(com, com_vel, contacts: Contacts, gravity, mass, config: Config) -> _Line:
  g_norm = jnp.linalg.norm(gravity, axis=-1)
  g_hat = gravity / g_norm[:, None]
  # The norm's derivative at 0 is 0/0: take it of a nonzero stand-in there.
  v2 = jnp.sum(com_vel * com_vel, axis=-1)
  speed = jnp.where(v2 > 0, jnp.sqrt(jnp.where(v2 > 0, v2, 1.0)), 0.0)
  zero_vel = speed <= config.zero_velocity_tol
  ex = jnp.array([1.0, 0.0, 0.0], com.dtype)
  v = jnp.where(zero_vel[:, None], ex, com_vel / jnp.where(zero_vel, 1.0, speed)[:, None])
  flywheel = config.angular_momentum_rate_max / (mass * g_norm) if config.flywheel else None
  data = walk_lp_data(contacts, com, v, g_hat, flywheel)
  return _Line(g_norm=g_norm, g_hat=g_hat, speed=speed, zero_vel=zero_vel, v=v, flywheel=flywheel, data_d=data,
               W_static_d=without_flywheel(data[0], contacts.points.shape[-2]))


def _solve_batch(com, com_vel, contacts: Contacts, gravity, mass, bad, no_contact, config: Config,
                 execution: Execution, compact=()) -> Result:
  """Judges a flat batch ``(B, ...)`` of states: the five stages, the verdict, the derivatives."""
  dt = com.dtype
  tol = config.tol(dt)
  K = contacts.points.shape[-2]
  layout = simplex.Layout(4 * K + 9, simplex.N_ROWS + 1) if config.flywheel else simplex.Layout(4 * K)
  kernel = execution.kernel(dt, flywheel=config.flywheel)
  # Kernels carry narrow LPs (simplex.Layout.width), built so by init.
  lay = layout._replace(width=_loop.pow2(layout.n_lam)) if kernel else layout
  ctx = Ctx(layout=lay, tol=tol, max_alpha=config.max_alpha, bland_after=config.bland_after,
            compact=compact, pieces=config.max_pieces, kernel=kernel, warps=execution.warps)
  cap, P = config.max_iterations, config.max_pieces
  line = _line(com, com_vel, contacts, gravity, mass, config)
  # The loops only decide the discrete path: no derivatives through pivots.
  sg = jax.lax.stop_gradient
  data = tuple(sg(x) for x in line.data_d)  # (W, a_walk, b0, b1)
  W, a_walk, b0, b1 = data
  W_static = sg(line.W_static_d)
  g_norm, speed, zero_vel = sg(line.g_norm), sg(line.speed), line.zero_vel
  invalid = bad | no_contact

  # Stage 1: Algorithm 1.
  walk_on = ~invalid & ~zero_vel
  lp_walk = batched_init(lay)(W, a_walk, b0, b1, 0.0, 1.0, tol)
  w = main_walk(lp_walk, speed, walk_on, g_norm, ctx, cap)
  stopped = walk_on & ((w.out == End.STOP) | (w.out == End.UNBOUNDED))

  # Stage 2: the static interval (and static equilibrium of zero-velocity states).
  need_static = stopped | (zero_vel & ~invalid)
  st = static_interval(W_static, b0, b1, need_static, zero_vel, lp_walk, ctx, cap)
  alpha_zv = w.alpha
  tol_a = tol * (1.0 + jnp.abs(alpha_zv))
  in_s = st.feasible & (st.s_min - tol_a <= alpha_zv) & (alpha_zv <= st.s_max + tol_a)
  beyond = st.feasible & (alpha_zv > st.s_max + tol_a)
  c32 = stopped & st.done & st.feasible & ~in_s & ~beyond

  # Stages 3 and 4 (C3.2): Algorithm 2, and C3.2.1's margin -ddalpha_min(s_min) from stage 1's tableau.
  wb = walk_back(data, speed, c32, st.s_min, g_norm, lp_walk, ctx, cap)
  reached = c32 & ((wb.out == End.C1) | (wb.out == End.UNBOUNDED))  # End.C1 here: reached s_min moving
  wm, margin_32 = margin_at(w, st.s_min, reached, g_norm, config.max_margin, ctx, cap)

  # The main walk's end with the replay's derivatives (values: the loop's).
  walk_d = (*line.data_d, line.g_norm, line.speed)
  r_alpha, r_dalpha, r_time, r_acc = replay.walk_path((*walk_d, jnp.zeros(com.shape[0], dt)), w, lp_walk.t_row,
                                                      layout, config.max_alpha, P)

  # Stage 5 (C3.3): restarts from the stop with the velocity reversed.
  rev = restarts(stopped & st.done & beyond, contacts, com, line.v, r_alpha, alpha_zv, st.s_min, st.s_max, r_time,
                 line.g_hat, line.g_norm, line.flywheel, ctx, cap, P, config.max_reversals)

  status, capturable = verdict.decide(verdict.Outcomes(
      invalid=bad, no_contact=no_contact, zero_vel=zero_vel, walk=w.out, static_timeout=need_static & ~st.done,
      static_feasible=st.feasible, in_interval=in_s, beyond=beyond, reversal=rev.code, walk_back=wb.out,
      reached=reached, repair=wm.out, short=c32 & (wb.out == End.STOP)))
  margin = verdict.margin(status, c32, w.dalpha, wb.dalpha, w.acc, margin_32, rev.margin, config.max_margin)

  # Derivatives of the main path (C1, C2, C3.1) through the replayed walk;
  # the values stay those of the loop.
  S = Status
  back = c32
  main = ((status == S.C1) | (status == S.C2) | (status == S.C3_1)) & ~back
  margin = jnp.where(main, jnp.where(status == S.C3_1, -r_acc, -r_dalpha), margin)
  w = w._replace(alpha=jnp.where(main, r_alpha, w.alpha), dalpha=jnp.where(main, r_dalpha, w.dalpha),
                 time=jnp.where(main, r_time, w.time))
  # C3.2 likewise: s_min from the static LP's final basis, Algorithm 2's walk
  # replayed up to it, and C3.2.1's margin on stage 4's basis.
  W_d, a_walk_d, b0_d, b1_d = line.data_d
  a_static_d = jnp.where(zero_vel[:, None], 0.0, -b1_d)
  s_min, margin_32_d = replay.loop_values(
      replay.c32_path, (st.s_min, margin_32), (line.W_static_d, W_d, a_static_d, a_walk_d, b0_d, b1_d, line.g_norm),
      (st.basis_min[:, :layout.n_rows], st.t_row_min, wm.lp.basis[:, :layout.n_rows], wm.lp.t_row))
  b_alpha, b_dalpha, b_time, _ = replay.walk_path((*walk_d, s_min), wb, wb.lp.t_row, layout, config.max_alpha, P,
                                                  False)
  c321 = (status == S.C3_2_1) & (wm.out != End.UNBOUNDED)
  margin = jnp.where(c321, margin_32_d, jnp.where(back & (status == S.C2), -b_dalpha, margin))
  wb = wb._replace(alpha=jnp.where(back, b_alpha, wb.alpha), dalpha=jnp.where(back, b_dalpha, wb.dalpha),
                   time=jnp.where(back, b_time, wb.time))
  return _result(com, line.v, status, capturable, margin, invalid | zero_vel, back, s_min, w, wb, rev,
                 st.done & st.feasible & stopped, st,
                 w.n_pivots + st.n_pivots + wb.n_pivots + jnp.where(reached, wm.n_pivots - w.n_pivots, 0))


def _result(com, v, status, capturable, margin, zero_out, back, s_min, w, wb, rev, has_s, st, n_pivots) -> Result:
  """The :class:`Result` of a flat batch: where each state ended, and its margin with the label's sign.

  ``zero_out``: the states judged without moving (invalid input, no contact,
  zero velocity); ``back``: the C3.2 states, which end on Algorithm 2's walk
  ``wb`` (C3.2.1 at ``s_min``); the C3.3 states that settled end on their
  restarts ``rev``, reported along the original ``v``.
  """
  S = Status
  is_rev = (status == S.C3_3_CAPTURABLE) | (status == S.C3_3_NOT_CAPTURABLE)
  alpha_end = jnp.where(status == S.C3_2_1, s_min, jnp.where(back, wb.alpha, w.alpha))
  dalpha_end = jnp.where((status == S.C1) | (status == S.C2) | (status == S.MAX_ITERATIONS),
                         jnp.where(back, wb.dalpha, w.dalpha), 0.0)
  alpha_end = jnp.where(zero_out, 0.0, alpha_end)
  dalpha_end = jnp.where(zero_out, 0.0, dalpha_end)
  stop_time = jnp.where(zero_out, 0.0, jnp.where(back, wb.time, jnp.where(is_rev, rev.time, w.time)))
  # After reversals the end is off the initial line's forward ray: report it
  # along the original v (dalpha_end may then be negative).
  final_com = jnp.where(is_rev[:, None], rev.com, com + alpha_end[:, None] * v)
  final_com_vel = jnp.where(is_rev[:, None], rev.com_vel, dalpha_end[:, None] * v)
  alpha_end = jnp.where(is_rev, jnp.sum((rev.com - com) * v, -1), alpha_end)
  dalpha_end = jnp.where(is_rev, jnp.sum(rev.com_vel * v, -1), dalpha_end)
  return Result(
      capturable=capturable,
      # The sign is the label's: rounding must not push a margin across 0.
      margin=jnp.where(zero_out, 0.0, jnp.where(capturable, jnp.maximum(margin, 0.0), jnp.minimum(margin, 0.0))),
      status=status,
      alpha_end=alpha_end,
      dalpha_end=dalpha_end,
      final_com=final_com,
      final_com_vel=final_com_vel,
      stop_time=stop_time,
      s_min=jnp.where(has_s, st.s_min, 0.0),
      s_max=jnp.where(has_s, st.s_max, 0.0),
      n_pivots=n_pivots + rev.n_pivots,
      n_pieces=w.n_pieces + wb.n_pieces + rev.n_pieces,
  )
