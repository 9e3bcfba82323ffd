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
  reported apart). The default active-set solver (``Settings.qp_solver``)
  either solves a QP or certifies it infeasible, so it ends a trial
  ``UNSOLVED`` only on a numerical failure; the rest of this item is about
  the ADMM solver. ADMM certifies infeasibility slowly on these QPs: on a
  sample of 327 budget-capped controller QPs, Clarabel called 252 infeasible,
  and the trials that stay capped step after step are the infeasible ones. A
  trial that went on would apply commands that violate the constraints (feet
  that pull on the ground). The default of 50 steps (50 ms) comes from
  a probe of ADMM's capped QPs against Clarabel (docs/paper_experiment_record.md): with 10, 3 of 107
  ``UNSOLVED`` ends of 256 flat trials and 2 of 13 on 4 contacts were QPs that
  Clarabel solves, and 4 of those 5 trials recover with 50; with 50, all 68
  ``UNSOLVED`` ends of the flat trials are infeasible QPs, and no trial whose
  QP ended infeasible with 10 recovers. The 4 that recover applied capped
  iterates within 0.03 of the constraints (the falls' capped runs: 16-97).

:func:`run_trials` advances a fixed batch of lanes in jitted chunks of steps
and, between chunks, gives the lanes of ended trials to queued ones, so the
cost follows the live trials and one batch size compiles.
:func:`best_of_variants` is the paper's ground truth: a trial that the first
controller fails is run again with the second, then the third.

A run longer than one sitting (a device call has a time limit) pauses and
resumes: with ``checkpoint=path`` and ``pause_after=seconds``, the queue
saves its whole state (the running trials' carry, the queue, the results so
far) to ``path`` once that much wall time has passed, and raises
:class:`Paused`; the same call made again resumes from ``path`` and gives the
results an uninterrupted run gives (same trials, same steps: the program is
deterministic), then deletes ``path``.
"""

from __future__ import annotations

import collections
import enum
import hashlib
import math
import os
import time
from pathlib import Path
from typing import Callable, NamedTuple, Optional, Sequence, Tuple, Union

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from capjax.balance import controller as ctl
from capjax.balance import active_set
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
    qp_iterations: ``(B,)`` QP solver iterations summed over the steps (ADMM's, or the
      active-set method's working-set changes).
    max_drift: ``(B,)`` largest contact-point displacement so far [m].
    qp_scale: the :class:`~capjax.balance.active_set.Scaling` of the trial's first QP, in which
      the active-set solver solves all its QPs (unused by ADMM, which scales each QP).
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
  qp_scale: active_set.Scaling


class Settings(NamedTuple):
  """Trial settings (static).

  Attributes:
    dt: control and integration step [s] (the paper's 1 ms).
    max_time: time cap [s]; recover_speed: ``||v||`` under which a trial has recovered;
    slip: contact displacement [m] that counts as a fall; chunk: steps per jitted call.
    max_unsolved: steps in a row without a QP solution that end a trial (``UNSOLVED``).
    centroidal_rows: give the QP the rows of the zero-angular-momentum and straight-path variants
      (:data:`capjax.balance.controller.ANALYSIS_VARIANTS`); 5 more rows for every variant.
    qp_solver: ``"active_set"`` (DAQP on the host, :mod:`capjax.balance.active_set`: exact, the
      default) or ``"admm"`` (:func:`capjax.balance.qp.solve_qp_batch`, on the device). The same QP;
      docs/benchmarks_balance.md compares their speed and their trials' verdicts.
    active_set: the active-set solver's :class:`~capjax.balance.active_set.ActiveSetSettings`.
    qp: the ADMM solver's :class:`~capjax.balance.qp.QPSettings` (its ``max_steps`` unused: see ``qp_stages``).
      ``eps`` 1e-3 suffices because the polish makes solutions exact where it
      succeeds; where it fails, ADMM goes on to 1e-4 and 1e-5. ``polish_bound_tol``
      1e-3 (2026-12-19, a probe at ``661822c`` on 128 mid-run lanes of the
      H200 run's checkpoint, 40 steps): polished QPs 68% -> 97%, ADMM iterations
      per step 50 -> 13, QPs past the second stage's 50 iterations 33% -> 4%.
    qp_stages: ``(iterations, fraction of the batch)`` of :func:`~capjax.balance.qp.solve_qp_batch`.
      By default every QP first gets only the polish of the last step's active
      set with 2 active-set updates (it solved 87% of the mid-trial QPs of 63
      flat-ground trials; the updates run only on the lanes the plain polish
      fails, gathered), and the rest, gathered a quarter of the batch at a
      time, up to 500 ADMM iterations.
  """

  dt: float = 1e-3
  max_time: float = 3.0
  recover_speed: float = 0.01
  slip: float = 0.1
  max_unsolved: int = 50
  chunk: int = 250
  qp: qp_lib.QPSettings = qp_lib.QPSettings(eps_abs=1e-3, eps_rel=1e-3, polish_updates=2, polish_bound_tol=1e-3)
  qp_stages: Tuple[Tuple[int, float], ...] = ((0, 1.0), (500, 0.25))
  gains: ctl.Gains = ctl.Gains()
  centroidal_rows: bool = False
  qp_solver: str = "active_set"
  active_set: active_set.ActiveSetSettings = active_set.ActiveSetSettings()


def start(model: mjx.Model, template: mjx.Data, robot: ctl.Robot, qpos, qvel, settings: Settings = Settings(),
          params: Optional[ctl.VariantParams] = None) -> Trial:
  """The :class:`Trial` carry at the pushed states ``qpos (B, nq)``, ``qvel (B, nv)``.

  With ``settings.centroidal_rows``, the trials of a zero-angular-momentum
  variant (``params``, per trial) start from
  :func:`~capjax.balance.controller.zero_angular_momentum_velocity` of their state.
  """
  terms = jax.vmap(lambda q, v: ctl.dynamics_terms(model, template, robot, q, v))(qpos, qvel)
  if settings.centroidal_rows and params is not None:
    zero_L = jax.vmap(lambda tm, q, v: ctl.zero_angular_momentum_velocity(tm, q, v, robot))(terms, qpos, qvel)
    qvel = jnp.where(params.zero_angular_momentum[:, None] > 0.5, zero_L, qvel)
  speed = jnp.linalg.norm(terms.com_vel, axis=-1, keepdims=True)
  line = jnp.where(speed > 1e-9, terms.com_vel / jnp.maximum(speed, 1e-9), 0.0)
  ref = ctl.Reference(q_posture=qpos[:, 7:], points0=terms.points, com0=terms.com, line=line)
  B = qpos.shape[0]
  n, m = ctl.qp_problem_size(robot, model.nv, settings.centroidal_rows)
  dt_ = qpos.dtype
  z = lambda *s: jnp.zeros((B,) + s, dt_)
  i0 = jnp.zeros(B, jnp.int32)
  warm = qp_lib.QPSolution(x=z(n), y=z(m), z=z(m), status=i0, iterations=i0, primal_residual=z(),
                           dual_residual=z(), rho=z() + settings.qp.rho, polished=jnp.zeros(B, bool))
  scale = active_set.Scaling(D=z(n) + 1, E=z(m) + 1, c=z() + 1)  # replaced at the first step
  return Trial(qpos=qpos, qvel=qvel, ref=ref, warm=warm, outcome=i0, time=z(), steps=i0, unsolved=i0,
               unsolved_run=i0, qp_iterations=i0, max_drift=z(), qp_scale=scale)


def _step(model, template, robot, variant, settings: Settings, t: Trial) -> Trial:
  """One control step of a batch of trials (leading axis: the trial; ``variant``: per-trial ``VariantParams``)."""
  terms = jax.vmap(lambda q, v: ctl.dynamics_terms(model, template, robot, q, v))(t.qpos, t.qvel)
  P, q, A, l, u = jax.vmap(lambda tm, q, v, r, p: ctl.balance_qp(tm, q, v, r, robot, p, settings.gains, settings.dt,
                                                        settings.centroidal_rows))(
      terms, t.qpos, t.qvel, t.ref, variant)
  running = t.outcome == Outcome.RUNNING
  if settings.qp_solver == "active_set":
    # A trial's first QP fixes the scaling of all its QPs (a batch-wide equilibration
    # only in steps where some trial starts: chunks that refill lanes).
    fresh = running & (t.steps == 0)
    pick = lambda new, old: jax.tree_util.tree_map(
        lambda a, b: jnp.where(fresh.reshape(fresh.shape + (1,) * (a.ndim - 1)), a, b), new, old)
    scale = jax.lax.cond(jnp.any(fresh),
                         lambda: pick(active_set.scaling(P, q, A, l, u, settings.active_set.ruiz_iterations),
                                      t.qp_scale),
                         lambda: t.qp_scale)
    sol = active_set.solve_batch(P, q, A, l, u, init=t.warm, active=running, scale=scale,
                                 bounds=ctl.bound_layout(robot, model.nv), settings=settings.active_set)
    t = t._replace(qp_scale=scale)
  elif settings.qp_solver == "admm":
    # Ended trials (still in the batch until the chunk ends) skip the hard-lane stages.
    sol = qp_lib.solve_qp_batch(P, q, A, l, u, settings=settings.qp, init=t.warm, stages=settings.qp_stages,
                                active=running)
  else:
    raise ValueError(f"unknown qp_solver {settings.qp_solver!r}; choose 'active_set' or 'admm'")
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

  ``variant_params`` is :meth:`capjax.balance.controller.Variant.params`, or
  per-trial arrays ``(B,)`` of it: data, so the three controllers share one
  compilation, and one batch can mix them.
  """
  template = mjx.make_data(model)

  def advance(trial: Trial, params: ctl.VariantParams) -> Trial:
    B = trial.qpos.shape[0]
    params = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,)), params)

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
    start: ``(qpos (B, nq), qvel (B, nv), VariantParams (B,) or None) -> Trial``.
    advance: ``(Trial, VariantParams) -> Trial``, ``settings.chunk`` steps (:func:`make_advance`).
    refill: ``(Trial, qpos, qvel, VariantParams, fill (B,), empty (B,)) -> Trial``: lanes ``fill``
      start anew from ``(qpos, qvel)``, lanes ``empty`` are marked ended (they hold no trial).
  """

  start: Callable
  advance: Callable
  refill: Callable


def make_program(model: mujoco.MjModel, robot: ctl.Robot, settings: Settings = Settings()) -> Program:
  """Compiles (lazily) the trial program; every variant and batch size reuses it."""
  mx = mjx.put_model(model)
  template = mjx.make_data(mx)
  start_fn = lambda q, v, p=None: start(mx, template, robot, q, v, settings, p)

  def refill(trial, qpos, qvel, params, fill, empty):
    new = start_fn(qpos, qvel, params)
    pick = lambda a, b: jnp.where(fill.reshape(fill.shape + (1,) * (a.ndim - 1)), a, b)
    return _mark_empty(jax.tree_util.tree_map(pick, new, trial), empty)

  return Program(start=jax.jit(start_fn), advance=make_advance(mx, robot, settings), refill=jax.jit(refill))


def _mark_empty(trial: Trial, empty) -> Trial:
  # A lane that holds no trial counts as ended, so it skips the QP's later stages.
  return trial._replace(outcome=jnp.where(empty, Outcome.TIMEOUT, trial.outcome).astype(jnp.int32))


def _bucket(n: int, smallest: int = 8) -> int:
  # Batches are padded to 2^k or 3 * 2^(k-1), so a shrinking batch compiles
  # few shapes and wastes at most a third of a batch.
  p = 1 << max(0, math.ceil(math.log2(max(n, 1))))
  return max(smallest, 3 * p // 4 if 3 * p // 4 >= n else p)


_SUMMARY = (("outcome", np.int32), ("time", float), ("steps", np.int32), ("unsolved", np.int32),
            ("qp_iterations", np.int64), ("max_drift", float))


class Paused(Exception):
  """A run stopped at its ``pause_after``; its state is in ``checkpoint`` (call again with it to resume)."""

  def __init__(self, checkpoint: Path, ended: int, total: int, seconds: float):
    super().__init__(f"paused after {seconds:.0f} s with {ended} trials ended and {total - ended} to go; "
                     f"the same call with checkpoint={str(checkpoint)!r} resumes")
    self.checkpoint, self.ended, self.total, self.seconds = checkpoint, ended, total, seconds


def _fingerprint(qpos, qvel, variants, settings: Settings, dtype, chain: bool, slots) -> str:
  # A checkpoint resumes only the run it came from: same states, variants, settings, dtype, queue.
  h = hashlib.sha256()
  for a in (qpos, qvel):
    h.update(np.ascontiguousarray(a, np.float64).tobytes())
  h.update(repr((tuple(v.name for v in variants), tuple(v.params() for v in variants), settings,
                 jnp.dtype(dtype).name, chain, slots)).encode())
  return h.hexdigest()


def _save_checkpoint(path: Path, fingerprint: str, trial: Trial, lane_state, lane_variant, pending, out, ran,
                     seconds: float) -> None:
  leaves = jax.tree_util.tree_leaves(trial)
  arrays = {f"trial_{i}": np.asarray(x) for i, x in enumerate(leaves)}
  arrays.update({f"out_{k}": v for k, v in out.items()})
  tmp = path.with_name(path.name + ".tmp.npz")
  # Compressed (about 0.75 of the plain size; 53 to 40 KB for 24 trials): a paused run travels to the
  # device, and is committed for the next session, with its states and the MuJoCo wheels, under the device
  # tool's 64 MiB.
  np.savez_compressed(tmp, fingerprint=fingerprint, lane_state=lane_state, lane_variant=lane_variant,
                      pending=np.asarray(list(pending), np.int64).reshape(-1, 2), ran=ran, seconds=seconds, **arrays)
  os.replace(tmp, path)  # never a half-written checkpoint, even if the call is killed while saving


def checkpoint_trials(f, template_fn) -> Tuple[Trial, np.ndarray, np.ndarray]:
  """The lanes of a checkpoint (an open ``np.load`` of one): ``(trial, lane_state, lane_variant)``.

  ``template_fn(B)`` starts ``B`` trials with the run's settings; only its
  structure is used (nothing runs). ``lane_state`` is each lane's state index
  (-1: empty), ``lane_variant`` its controller. Its settings need not be the
  run's: a probe can advance a run's lanes with other settings.
  """
  lane_state, lane_variant = f["lane_state"], f["lane_variant"]
  treedef = jax.tree_util.tree_structure(jax.eval_shape(lambda: template_fn(lane_state.size)))
  trial = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(f[f"trial_{i}"]) for i in range(treedef.num_leaves)])
  return trial, lane_state.copy(), lane_variant.copy()


def _load_checkpoint(path: Path, fingerprint: str, template_fn):
  with np.load(path) as f:
    if str(f["fingerprint"]) != fingerprint:
      raise ValueError(f"checkpoint {path} belongs to another run (other states, variants, settings, dtype or "
                       "slots); delete it to start afresh")
    trial, lane_state, lane_variant = checkpoint_trials(f, template_fn)
    out = {k: f[f"out_{k}"] for k, _ in _SUMMARY}
    pending = collections.deque(tuple(int(x) for x in row) for row in f["pending"])
    return trial, lane_state, lane_variant, pending, out, f["ran"].copy(), float(f["seconds"])


def _collect_ended(host, lane_state, lane_variant, out, ran, pending, V: int) -> None:
  """Moves the summaries of the trials that ended in this chunk from their lanes to ``out`` and ``ran``.

  ``host``: the chunk's per-lane summaries (``(S,)`` per field of ``_SUMMARY``); ``lane_state`` ``(S,)`` (the
  state in each lane, -1 for none) and ``lane_variant`` ``(S,)``; ``out[k]`` and ``ran`` ``(V, B)``. An ended
  lane is freed (its ``lane_state`` set to -1); with ``pending`` (chained variants), a trial that did not recover
  is queued again with the next variant. Updates the arrays and the queue in place.
  """
  ended = (lane_state >= 0) & (host["outcome"] != Outcome.RUNNING)
  for lane in np.nonzero(ended)[0]:
    i, j = lane_state[lane], lane_variant[lane]
    for k, _ in _SUMMARY:
      out[k][j, i] = host[k][lane]
    ran[j, i] = True
    if pending is not None and host["outcome"][lane] != Outcome.RECOVERED and j + 1 < V:
      pending.append((i, j + 1))
    lane_state[lane] = -1


def _shrink(trial, lane_state, lane_variant):
  """The running lanes packed into the smallest batch of :func:`_bucket` that holds them.

  Returns ``(trial, lane_state, lane_variant)`` of that size; the padding lanes are copies of a running trial,
  marked ended, with ``lane_state`` -1.
  """
  keep = np.nonzero(lane_state >= 0)[0]
  size = _bucket(keep.size)
  sel = np.concatenate([keep, np.repeat(keep[-1:] if keep.size else [0], size - keep.size)])
  trial = jax.tree_util.tree_map(lambda x: x[sel], trial)
  lane_state = np.concatenate([lane_state[keep], np.full(size - keep.size, -1)])
  lane_variant = np.concatenate([lane_variant[keep], np.zeros(size - keep.size, int)])
  return _mark_empty(trial, jnp.asarray(lane_state < 0)), lane_state, lane_variant


def _run_queue(model, robot, qpos, qvel, variants, settings: Settings, progress, dtype, program, chain: bool,
               slots: Optional[int], checkpoint: Optional[Union[str, Path]] = None,
               pause_after: Optional[float] = None):
  """Runs the trials ``(state, variant)`` through a fixed batch of ``slots`` lanes.

  Between chunks, ended trials leave their lane and queued ones take it (one
  compiled batch size while the queue lasts, where shrinking batches would
  compile a new size each time); with ``chain``, a state whose trial did not
  recover is queued again with the next variant; without, every state is
  queued with every variant from the start. Once the queue is empty and
  at most a quarter of the lanes are busy, the batch shrinks (see :func:`_bucket`).
  With ``checkpoint``, resumes from that file if it exists, and saves to it and
  raises :class:`Paused` after a chunk that ends past ``pause_after`` seconds
  of this call, never before the call's first chunk (see the module docstring).

  Returns ``(results, ran, seconds)``: ``results[k]`` is ``(len(variants), B)``
  per summary field ``k``, ``ran (len(variants), B)`` says which trials ran.
  """
  t0 = time.perf_counter()
  dtype = dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
  program = program or make_program(model, robot, settings)
  B, V = qpos.shape[0], len(variants)
  out = {k: np.zeros((V, B), dt) for k, dt in _SUMMARY}
  ran = np.zeros((V, B), bool)
  if B == 0:
    return out, ran, 0.0
  if not settings.centroidal_rows and any(v.needs_centroidal_rows for v in variants):
    raise ValueError("variants " + ", ".join(v.name for v in variants if v.needs_centroidal_rows)
                     + " need Settings(centroidal_rows=True)")
  # (V,) per field: a lane's parameters are a gather by its variant.
  table = jax.tree_util.tree_map(lambda *xs: np.array([float(x) for x in xs]), *[v.params() for v in variants])
  lane_params = lambda: jax.tree_util.tree_map(lambda col: jnp.asarray(col[lane_variant], dtype), table)
  pending = collections.deque((i, j) for j in range(1 if chain else V) for i in range(B))
  n_trials = B if chain else B * V  # without chain every trial is queued at once
  S = _bucket(min(n_trials, slots or n_trials))
  lane_state = np.full(S, -1)
  lane_variant = np.zeros(S, int)

  def fill(trial, lanes):
    """Puts queued trials into ``lanes`` (free ones), marks the rest of them empty."""
    q, v = np.repeat(qpos[:1], S, 0), np.repeat(qvel[:1], S, 0)
    put = np.zeros(S, bool)
    for lane in lanes:
      if not pending:
        break
      i, j = pending.popleft()
      lane_state[lane], lane_variant[lane] = i, j
      q[lane], v[lane] = qpos[i], qvel[i]
      put[lane] = True
    empty = np.zeros(S, bool)
    empty[lanes] = ~put[lanes]
    lane_state[empty] = -1
    q, v = jnp.asarray(q, dtype), jnp.asarray(v, dtype)
    if trial is None:
      return _mark_empty(program.start(q, v, lane_params()), jnp.asarray(empty))
    return program.refill(trial, q, v, lane_params(), jnp.asarray(put), jnp.asarray(empty))

  checkpoint = Path(checkpoint) if checkpoint is not None else None
  fingerprint = _fingerprint(qpos, qvel, variants, settings, dtype, chain, slots) if checkpoint else ""
  before = 0.0  # wall time of earlier calls of a resumed run
  if checkpoint is not None and checkpoint.exists():
    zeros = lambda n, x: jnp.zeros((n,) + x.shape[1:], dtype)
    template = lambda n: program.start(zeros(n, qpos), zeros(n, qvel),
                                       jax.tree_util.tree_map(lambda c: jnp.zeros(n, dtype), table))
    trial, lane_state, lane_variant, pending, out, ran, before = _load_checkpoint(checkpoint, fingerprint, template)
    S = lane_state.size
    if progress:
      progress(f"resumed from {checkpoint}: {int(ran.sum())} trials ended, {len(pending)} queued, "
               f"{int((lane_state >= 0).sum())} running in {S} lanes, {before:.0f} s before")
  else:
    trial = fill(None, np.arange(S))
  chunks = 0  # of this call: every call advances at least one chunk, so pausing always makes progress
  while (lane_state >= 0).any():
    if pause_after is not None and checkpoint is not None and chunks and time.perf_counter() - t0 > pause_after:
      seconds = before + time.perf_counter() - t0
      _save_checkpoint(checkpoint, fingerprint, trial, lane_state, lane_variant, pending, out, ran, seconds)
      raise Paused(checkpoint, int(ran.sum()), int(ran.sum() + len(pending) + (lane_state >= 0).sum()), seconds)
    trial = program.advance(trial, lane_params())
    chunks += 1
    # Only the per-trial summaries come to the host, not the QP warm starts.
    host = {k: np.asarray(getattr(trial, k)) for k, _ in _SUMMARY}
    _collect_ended(host, lane_state, lane_variant, out, ran, pending if chain else None, V)
    if progress:
      progress(f"{int(ran.sum())} trials ended, {len(pending)} queued, {int((lane_state >= 0).sum())} running "
               f"in {S} lanes, {time.perf_counter() - t0:.0f} s wall")
    free = np.nonzero(lane_state < 0)[0]
    if pending:
      trial = fill(trial, free)
    elif (lane_state >= 0).sum() <= S // 4 and S > _bucket(1):
      trial, lane_state, lane_variant = _shrink(trial, lane_state, lane_variant)
      S = lane_state.size
  if checkpoint is not None and checkpoint.exists():
    checkpoint.unlink()  # the run is complete: a later call starts afresh
  return out, ran, before + time.perf_counter() - t0


def run_trials(model: mujoco.MjModel, robot: ctl.Robot, qpos: np.ndarray, qvel: np.ndarray,
               variant: ctl.Variant = ctl.VARIANTS[0], settings: Settings = Settings(),
               progress: Optional[Callable[[str], None]] = None, dtype=None,
               program: Optional[Program] = None, slots: Optional[int] = None,
               checkpoint: Optional[Union[str, Path]] = None, pause_after: Optional[float] = None) -> Trials:
  """Runs one controller variant from every state ``qpos (B, nq)``, ``qvel (B, nv)`` to its end.

  At most ``slots`` trials run at once (default: all); see :func:`_run_queue`.
  Pass the ``program`` of :func:`make_program` to reuse its compilations across calls.
  ``checkpoint``, ``pause_after``: pause and resume (module docstring; raises :class:`Paused`).
  """
  return run_variants(model, robot, qpos, qvel, (variant,), settings, progress, dtype, program, slots,
                      checkpoint, pause_after)[0]


def run_variants(model: mujoco.MjModel, robot: ctl.Robot, qpos: np.ndarray, qvel: np.ndarray,
                 variants: Sequence[ctl.Variant], settings: Settings = Settings(),
                 progress: Optional[Callable[[str], None]] = None, dtype=None,
                 program: Optional[Program] = None, slots: Optional[int] = None,
                 checkpoint: Optional[Union[str, Path]] = None,
                 pause_after: Optional[float] = None) -> Tuple[Trials, ...]:
  """Runs every variant from every state (the analysis of Sec. V-D): one :class:`Trials` per variant.

  All ``len(variants) x B`` trials share one queue of ``slots`` lanes, so the
  variants run side by side; each :class:`Trials` reports the whole run's wall time.
  ``checkpoint``, ``pause_after``: pause and resume (module docstring; raises :class:`Paused`).
  """
  out, _, seconds = _run_queue(model, robot, qpos, qvel, tuple(variants), settings, progress, dtype, program, False,
                               slots, checkpoint, pause_after)
  return tuple(Trials(**{k: v[j] for k, v in out.items()}, seconds=seconds, variant=variants[j].name)
               for j in range(len(variants)))


def com_paths(model: mujoco.MjModel, robot: ctl.Robot, qpos: np.ndarray, qvel: np.ndarray,
              variant: ctl.Variant = ctl.VARIANTS[0], settings: Settings = Settings(), every: int = 10,
              dtype=None, program: Optional[Program] = None) -> Tuple[np.ndarray, Trials]:
  """Runs one variant from every state, as :func:`run_trials` does, and records the CoM every ``every`` steps.

  Returns ``(paths, trials)``: ``paths`` is ``(B, n, 3)`` [m] with ``n = ceil(max_time / (dt every)) + 1``,
  the first point the initial CoM; after a trial ends its path repeats its last point.
  (Fig. 7 of the paper: the simulated CoM paths against the predicted straight line.)
  A ``program`` passed in must be ``make_program(model, robot, settings._replace(chunk=every))``
  (every variant and batch size reuse it).
  """
  dtype = dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
  program = program or make_program(model, robot, settings._replace(chunk=int(every)))
  mx = mjx.put_model(model)
  template = mjx.make_data(mx)
  com = jax.jit(jax.vmap(lambda q: ctl.dynamics_terms(mx, template, robot, q, jnp.zeros(mx.nv, q.dtype)).com))
  B = qpos.shape[0]
  params = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, dtype), (B,)), variant.params())
  t0 = time.perf_counter()
  trial = program.start(jnp.asarray(qpos, dtype), jnp.asarray(qvel, dtype), params)
  points = [np.asarray(com(trial.qpos))]
  for _ in range(math.ceil(settings.max_time / (settings.dt * every) - 1e-9)):
    trial = program.advance(trial, params)
    points.append(np.asarray(com(trial.qpos)))
    if not np.any(np.asarray(trial.outcome) == Outcome.RUNNING):
      break
  n = math.ceil(settings.max_time / (settings.dt * every) - 1e-9) + 1
  paths = np.stack(points, 1)
  paths = np.concatenate([paths, np.repeat(paths[:, -1:], n - paths.shape[1], 1)], 1)
  host = {k: np.asarray(getattr(trial, k)).astype(dt) for k, dt in _SUMMARY}
  return paths, Trials(**host, seconds=time.perf_counter() - t0, variant=variant.name)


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
                     progress=None, dtype=None, slots: Optional[int] = None,
                     checkpoint: Optional[Union[str, Path]] = None, pause_after: Optional[float] = None,
                     program: Optional[Program] = None) -> GroundTruth:
  """Runs ``variants`` in turn, each on the trials that every earlier one failed (Sec. V-A).

  All variants share one batch of ``slots`` lanes (default: as many as states):
  a state that the first variant fails is queued for the second at once.
  Each variant's :class:`Trials` then reports the whole run's wall time.
  ``checkpoint``, ``pause_after``: pause and resume (module docstring; raises :class:`Paused`).
  ``program``: :func:`make_program`'s, to reuse its compilations across calls.
  """
  out, ran, seconds = _run_queue(model, robot, qpos, qvel, tuple(variants), settings, progress, dtype, program, True,
                                 slots, checkpoint, pause_after)
  B = qpos.shape[0]
  recovered = ran & (out["outcome"] == Outcome.RECOVERED)
  solved_by = np.where(recovered.any(0), np.argmax(recovered, 0), -1).astype(np.int32)
  last = np.where(ran.any(0), ran.shape[0] - 1 - np.argmax(ran[::-1], 0), 0)
  outcome = out["outcome"][last, np.arange(B)].astype(np.int32)
  runs = tuple((np.nonzero(ran[j])[0], Trials(**{k: v[j][ran[j]] for k, v in out.items()}, seconds=seconds,
                                               variant=variants[j].name))
               for j in range(len(variants)) if ran[j].any())
  return GroundTruth(fell=solved_by < 0, outcome=outcome, solved_by=solved_by, per_variant=runs)
