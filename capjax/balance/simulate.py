"""Trials of the balance controller: the ground truth of the paper's Sec. V-B.

A trial starts from a pushed state ``(q, v)`` and runs the controller of
:mod:`capjax.balance.controller` in closed loop on the rigid-contact dynamics it
assumes: each step solves the QP, then integrates its accelerations by
semi-implicit Euler (``v += dt dv``, ``q = integrate(q, v, dt)``), so the
contacts hold exactly as long as the QP is feasible. A trial ends

* ``RECOVERED`` once ``||v|| < 0.01`` (the paper's test);
* ``INFEASIBLE`` when the QP has no solution (a fall, as in the paper);
* ``SLIPPED`` when a contact point is more than 10 cm from where it started (a fall);
* ``TIMEOUT`` at ``max_time`` without either (counted as a fall, reported apart);
* ``UNSOLVED`` when the QP solver used its whole budget without a solution or
  an infeasibility certificate on ``max_unsolved`` steps in a row (a fall,
  reported apart). ADMM certifies infeasibility slowly on these QPs: on a
  sample of 327 budget-capped controller QPs, Clarabel called 252 infeasible,
  and the trials that stay capped step after step are the infeasible ones. A
  trial that went on would apply commands that violate the constraints (feet
  that pull on the ground).

:func:`run_trials` advances a batch in jitted chunks of steps and, between
chunks, drops the trials that have ended, so the cost follows the live ones.
:func:`best_of_variants` is the paper's ground truth: a trial that the first
controller fails is run again with the second, then the third.
"""

from __future__ import annotations

import enum
import math
import time
from typing import Callable, NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from capjax.balance import controller as ctl
from capjax.balance import qp as qp_lib


class Outcome(enum.IntEnum):
  """How a trial ended (0 while it runs)."""

  RUNNING = 0
  RECOVERED = 1
  INFEASIBLE = 2
  SLIPPED = 3
  TIMEOUT = 4
  #: The QP hit its iteration budget on ``max_unsolved`` steps in a row (a fall, reported apart).
  UNSOLVED = 5


class Trial(NamedTuple):
  """The carry of a batch of trials (leading axis: the trial).

  Attributes:
    qpos: ``(B, nq)``; qvel: ``(B, nv)`` the robot state.
    ref: the :class:`capjax.balance.controller.Reference` of each trial.
    warm: the last step's QP solution (the next step's warm start).
    outcome: ``(B,)`` int32 :class:`Outcome`; time: ``(B,)`` time simulated [s].
    steps: ``(B,)`` control steps done; unsolved: ``(B,)`` steps whose QP hit its cap;
    unsolved_run: ``(B,)`` of those, the ones in a row up to now.
    qp_iterations: ``(B,)`` ADMM iterations summed over the steps.
    max_drift: ``(B,)`` largest contact-point displacement so far [m].
  """

  qpos: jax.Array
  qvel: jax.Array
  ref: ctl.Reference
  warm: qp_lib.QPSolution
  outcome: jax.Array
  time: jax.Array
  steps: jax.Array
  unsolved: jax.Array
  unsolved_run: jax.Array
  qp_iterations: jax.Array
  max_drift: jax.Array


class Settings(NamedTuple):
  """Trial settings (static).

  Attributes:
    dt: control and integration step [s] (the paper's 1 ms).
    max_time: time cap [s]; recover_speed: ``||v||`` under which a trial has recovered;
    slip: contact displacement [m] that counts as a fall; chunk: steps per jitted call.
    max_unsolved: steps in a row without a QP solution that end a trial (``UNSOLVED``).
    qp: the QP solver's :class:`~capjax.balance.qp.QPSettings` (its ``max_steps`` unused: see ``qp_stages``).
      ``eps`` 1e-3 suffices because the polish makes solutions exact where it
      succeeds; where it fails, ADMM goes on to 1e-4 and 1e-5.
    qp_stages: ``(iterations, fraction of the batch)`` of :func:`~capjax.balance.qp.solve_qp_batch`:
      every QP gets up to 50 iterations, the hardest eighth up to 450 more.
  """

  dt: float = 1e-3
  max_time: float = 3.0
  recover_speed: float = 0.01
  slip: float = 0.1
  max_unsolved: int = 10
  chunk: int = 250
  qp: qp_lib.QPSettings = qp_lib.QPSettings(eps_abs=1e-3, eps_rel=1e-3)
  qp_stages: Tuple[Tuple[int, float], ...] = ((50, 1.0), (450, 0.125))
  gains: ctl.Gains = ctl.Gains()


def start(model: mjx.Model, template: mjx.Data, robot: ctl.Robot, qpos, qvel, settings: Settings = Settings()) -> Trial:
  """The :class:`Trial` carry at the pushed states ``qpos (B, nq)``, ``qvel (B, nv)``."""
  terms = jax.vmap(lambda q, v: ctl.dynamics_terms(model, template, robot, q, v))(qpos, qvel)
  speed = jnp.linalg.norm(terms.com_vel, axis=-1, keepdims=True)
  line = jnp.where(speed > 1e-9, terms.com_vel / jnp.maximum(speed, 1e-9), 0.0)
  ref = ctl.Reference(q_posture=qpos[:, 7:], points0=terms.points, com0=terms.com, line=line)
  B = qpos.shape[0]
  n, m = ctl.qp_problem_size(robot, model.nv)
  dt_ = qpos.dtype
  z = lambda *s: jnp.zeros((B,) + s, dt_)
  i0 = jnp.zeros(B, jnp.int32)
  warm = qp_lib.QPSolution(x=z(n), y=z(m), z=z(m), status=i0, iterations=i0, primal_residual=z(),
                           dual_residual=z(), rho=z() + settings.qp.rho, polished=jnp.zeros(B, bool))
  return Trial(qpos=qpos, qvel=qvel, ref=ref, warm=warm, outcome=i0, time=z(), steps=i0, unsolved=i0,
               unsolved_run=i0, qp_iterations=i0, max_drift=z())


def _step(model, template, robot, variant, settings: Settings, t: Trial) -> Trial:
  """One control step of a batch of trials (leading axis: the trial)."""
  per_trial = lambda f: jax.vmap(f, in_axes=(0,) * 4)
  terms = jax.vmap(lambda q, v: ctl.dynamics_terms(model, template, robot, q, v))(t.qpos, t.qvel)
  P, q, A, l, u = per_trial(lambda tm, q, v, r: ctl.balance_qp(tm, q, v, r, robot, variant, settings.gains,
                                                                settings.dt))(terms, t.qpos, t.qvel, t.ref)
  # Ended trials (still in the batch until the chunk ends) skip the hard-lane stages.
  sol = qp_lib.solve_qp_batch(P, q, A, l, u, settings=settings.qp, init=t.warm, stages=settings.qp_stages,
                              active=t.outcome == Outcome.RUNNING)
  cmd = jax.vmap(lambda tm, s: ctl.command(tm, s, robot))(terms, sol)
  return jax.vmap(lambda t, terms, cmd: _advance_one(settings, t, terms, cmd))(t, terms, cmd)


def _advance_one(settings: Settings, t: Trial, terms: ctl.Terms, cmd: ctl.Command) -> Trial:
  """Integrates one trial over one step with its command, and decides whether it has ended."""
  sol = cmd.solution
  infeasible = sol.status == qp_lib.QPStatus.PRIMAL_INFEASIBLE
  qvel = t.qvel + settings.dt * cmd.dv
  qpos = ctl.integrate_qpos(t.qpos, qvel, settings.dt)
  drift = jnp.max(jnp.linalg.norm(terms.points - t.ref.points0, axis=-1))
  max_drift = jnp.maximum(t.max_drift, drift)
  time_ = t.time + settings.dt
  unsolved = sol.status == qp_lib.QPStatus.MAX_STEPS
  unsolved_run = jnp.where(unsolved, t.unsolved_run + 1, 0)
  outcome = jnp.select(
      [infeasible, max_drift > settings.slip, unsolved_run >= settings.max_unsolved,
       jnp.linalg.norm(qvel) < settings.recover_speed, time_ >= settings.max_time - 0.5 * settings.dt],
      [Outcome.INFEASIBLE, Outcome.SLIPPED, Outcome.UNSOLVED, Outcome.RECOVERED, Outcome.TIMEOUT],
      Outcome.RUNNING).astype(jnp.int32)
  # An infeasible step changes nothing: the trial ends where the QP failed.
  keep = lambda new, old: jnp.where(infeasible, old, new)
  return t._replace(qpos=keep(qpos, t.qpos), qvel=keep(qvel, t.qvel), warm=sol, outcome=outcome, time=time_,
                    steps=t.steps + 1, unsolved=t.unsolved + unsolved, unsolved_run=unsolved_run,
                    qp_iterations=t.qp_iterations + sol.iterations, max_drift=max_drift)


def make_advance(model: mjx.Model, robot: ctl.Robot, settings: Settings = Settings()):
  """A jitted ``advance(trial, variant_params) -> trial`` running ``settings.chunk`` steps of every live trial.

  ``variant_params`` is :meth:`capjax.balance.controller.Variant.params`: data,
  so the three controllers share one compilation.
  """
  template = mjx.make_data(model)

  def advance(trial: Trial, params: ctl.VariantParams) -> Trial:
    def one(_, t):
      new = _step(model, template, robot, params, settings, t)
      live = t.outcome == Outcome.RUNNING
      return jax.tree_util.tree_map(lambda a, b: jnp.where(live.reshape(live.shape + (1,) * (a.ndim - 1)), a, b),
                                    new, t)
    return jax.lax.fori_loop(0, settings.chunk, one, trial)

  return jax.jit(advance)


class Trials(NamedTuple):
  """Per-trial results of :func:`run_trials` (numpy, in the input order).

  Attributes:
    outcome: ``(B,)`` :class:`Outcome`; time: ``(B,)`` when it ended [s];
    steps, unsolved, qp_iterations, max_drift: as in :class:`Trial`;
    seconds: wall time of the whole batch [s]; variant: its name.
  """

  outcome: np.ndarray
  time: np.ndarray
  steps: np.ndarray
  unsolved: np.ndarray
  qp_iterations: np.ndarray
  max_drift: np.ndarray
  seconds: float
  variant: str


class Program(NamedTuple):
  """The jitted pieces of a batch of trials for one robot and scene (build once: :func:`make_program`).

  Attributes:
    start: ``(qpos (B, nq), qvel (B, nv)) -> Trial``.
    advance: ``(Trial, VariantParams) -> Trial``, ``settings.chunk`` steps (:func:`make_advance`).
  """

  start: Callable
  advance: Callable


def make_program(model: mujoco.MjModel, robot: ctl.Robot, settings: Settings = Settings()) -> Program:
  """Compiles (lazily) the trial program; every variant and batch size reuses it."""
  mx = mjx.put_model(model)
  template = mjx.make_data(mx)
  return Program(start=jax.jit(lambda q, v: start(mx, template, robot, q, v, settings)),
                 advance=make_advance(mx, robot, settings))


def _bucket(n: int, smallest: int = 8) -> int:
  # Batches are padded to 2^k or 3 * 2^(k-1), so a shrinking batch compiles
  # few shapes and wastes at most a third of a batch.
  p = 1 << max(0, math.ceil(math.log2(max(n, 1))))
  return max(smallest, 3 * p // 4 if 3 * p // 4 >= n else p)


def run_trials(model: mujoco.MjModel, robot: ctl.Robot, qpos: np.ndarray, qvel: np.ndarray,
               variant: ctl.Variant = ctl.VARIANTS[0], settings: Settings = Settings(),
               progress: Optional[Callable[[str], None]] = None, dtype=None,
               program: Optional[Program] = None) -> Trials:
  """Runs one controller variant from every state ``qpos (B, nq)``, ``qvel (B, nv)`` to its end.

  Between chunks of ``settings.chunk`` steps the ended trials leave the batch
  (padded to few sizes, see :func:`_bucket`, so few shapes compile). Pass the
  ``program`` of :func:`make_program` to reuse its compilations across calls.
  """
  t0 = time.perf_counter()
  dtype = dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
  start_fn, advance = program or make_program(model, robot, settings)
  B = qpos.shape[0]
  out = {k: np.zeros(B, dt) for k, dt in (("outcome", np.int32), ("time", float), ("steps", np.int32),
                                          ("unsolved", np.int32), ("qp_iterations", np.int64),
                                          ("max_drift", float))}
  if B == 0:
    return Trials(**out, seconds=0.0, variant=variant.name)
  idx = np.arange(B)
  size = _bucket(B)
  pad = lambda x: np.concatenate([x, np.repeat(x[-1:], size - x.shape[0], 0)])
  trial = start_fn(jnp.asarray(pad(qpos), dtype), jnp.asarray(pad(qvel), dtype))
  params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), variant.params())
  while idx.size:
    trial = advance(trial, params)
    # Only the per-trial summaries come to the host, not the QP warm starts.
    host = {k: np.asarray(getattr(trial, k))[:idx.size] for k in out}
    ended = host["outcome"] != Outcome.RUNNING
    for k in out:
      out[k][idx[ended]] = host[k][ended]
    if progress:
      progress(f"{variant.name}: {int(np.sum(out['outcome'] != 0))}/{B} ended, "
               f"t = {float(host['time'].max()):.2f} s, {time.perf_counter() - t0:.0f} s wall")
    keep = np.nonzero(~ended)[0]
    idx = idx[keep]
    if not idx.size:
      break
    new_size = _bucket(idx.size)
    sel = np.concatenate([keep, np.repeat(keep[-1:], new_size - keep.size)])
    trial = jax.tree_util.tree_map(lambda x: x[sel], trial)
  return Trials(**out, seconds=time.perf_counter() - t0, variant=variant.name)


class GroundTruth(NamedTuple):
  """The paper's ground truth: the best of the controller variants.

  Attributes:
    fell: ``(B,)`` bool, no variant recovered.
    outcome: ``(B,)`` the :class:`Outcome` of the last variant run on each trial.
    solved_by: ``(B,)`` index of the variant that recovered (-1: none).
    per_variant: the :class:`Trials` of each variant, run on the trials all earlier ones failed.
  """

  fell: np.ndarray
  outcome: np.ndarray
  solved_by: np.ndarray
  per_variant: tuple


def best_of_variants(model: mujoco.MjModel, robot: ctl.Robot, qpos: np.ndarray, qvel: np.ndarray,
                     variants: Sequence[ctl.Variant] = ctl.VARIANTS, settings: Settings = Settings(),
                     progress=None, dtype=None) -> GroundTruth:
  """Runs ``variants`` in turn, each on the trials that every earlier one failed (Sec. V-A)."""
  B = qpos.shape[0]
  outcome = np.zeros(B, np.int32)
  solved_by = np.full(B, -1, np.int32)
  todo = np.arange(B)
  runs = []
  program = make_program(model, robot, settings)
  for i, variant in enumerate(variants):
    r = run_trials(model, robot, qpos[todo], qvel[todo], variant, settings, progress, dtype, program)
    runs.append((todo, r))
    outcome[todo] = r.outcome
    ok = r.outcome == Outcome.RECOVERED
    solved_by[todo[ok]] = i
    todo = todo[~ok]
    if not todo.size:
      break
  return GroundTruth(fell=solved_by < 0, outcome=outcome, solved_by=solved_by, per_variant=tuple(runs))
