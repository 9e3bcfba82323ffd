"""Push-recovery rollouts in MJX, labelled by the capturability engine (paper Sec. V-B).

From a scene's standing keyframe a random push changes the generalized velocity
inside the null space of the contact points' Jacobian (the contact points stay
still, as in the paper); a swappable controller then tries to hold the initial
posture. :func:`make_rollout` simulates a batch of pushes (``vmap`` over
environments, ``lax.scan`` over time) and records one state every
``record_every`` steps; :func:`label_rollout` judges every recorded ``(env, t)``
state with :func:`capjax.capturability` and the two capture-point margins
(:func:`baseline_margins`, from the same centroidal states), finds the simulated
outcome (fell: a contact point slid more than ``slide_limit``, or the base
dropped below ``min_base_height``, or the state diverged; see
:func:`label_rollout`) and how long before the fall each predictor warned: the
engine's margin (went and stayed <= 0), a CoM-height heuristic (the CoM dropped
``height_drop`` below its start and stayed there) and the capture-point margins.
:mod:`capjax.mjx.experiment` runs the whole experiment.

The default controller is a joint PD to the initial posture plus MuJoCo's bias
forces (``qfrc_bias``) on the actuated joints, clipped to the torque limits: a
much weaker balance controller than the paper's inverse-dynamics QP (App. D), so
falls come sooner than with HRP-2's.
"""

from __future__ import annotations

from typing import Callable, Dict, NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

import capjax
from capjax import baselines as cp_baselines
from capjax.mjx import bridge
from capjax.types import CentroidalState, Config

#: ``controller(mjx_model, mjx_data, target_qpos) -> ctrl (nu,)``.
Controller = Callable[[mjx.Model, mjx.Data, jax.Array], jax.Array]


def actuated_joints(model) -> Tuple[np.ndarray, np.ndarray]:
  """``(qpos_adr, dof_adr)``, each ``(nu,)``: where each actuator's joint sits in qpos / qvel."""
  jnt = np.asarray(model.actuator_trnid)[:, 0]
  return np.asarray(model.jnt_qposadr)[jnt], np.asarray(model.jnt_dofadr)[jnt]


def pd_controller(kp_per_torque: float = 5.0, kd_per_kp: float = 0.05) -> Controller:
  """Joint PD to ``target_qpos`` plus bias compensation, clipped to ``ctrlrange``.

  ``tau = qfrc_bias + kp (q* - q) - kd dq`` per actuated joint, with ``kp =
  kp_per_torque * tau_max`` [Nm/rad] (stiffer where the motor is stronger) and ``kd
  = kd_per_kp * kp`` [Nm s/rad]. ``qfrc_bias`` holds gravity and Coriolis terms of
  the links beyond each joint as if the base were fixed; the PD error carries the
  rest (e.g. the upper body's weight on the knees).
  """

  def controller(m: mjx.Model, d: mjx.Data, target_qpos: jax.Array) -> jax.Array:
    qadr, vadr = actuated_joints(m)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    kp = kp_per_torque * jnp.maximum(jnp.abs(lo), jnp.abs(hi))
    tau = d.qfrc_bias[..., vadr] + kp * (target_qpos[..., qadr] - d.qpos[..., qadr]) - kd_per_kp * kp * d.qvel[..., vadr]
    return jnp.clip(tau, lo, hi)

  return controller


class PushBasis(NamedTuple):
  """Host-side data of a scene's keyframe for sampling pushes (all numpy).

  Attributes:
    null: ``(nv, r)`` orthonormal basis of the null space of the contact-point Jacobian.
    com_jac: ``(3, nv)`` CoM Jacobian.
    contact_body: ``(P,)`` int robot body of each initial contact point.
    contact_local: ``(P, 3)`` the point in that body's frame [m].
    contact_world: ``(P, 3)`` the point in the world [m].
  """

  null: np.ndarray
  com_jac: np.ndarray
  contact_body: np.ndarray
  contact_local: np.ndarray
  contact_world: np.ndarray


def push_basis(model: mujoco.MjModel, qpos: Optional[np.ndarray] = None) -> PushBasis:
  """The null space of the contact points' Jacobian at ``qpos`` (default keyframe 0)."""
  d = mujoco.MjData(model)
  d.qpos[:] = model.key_qpos[0] if qpos is None else qpos
  mujoco.mj_forward(model, d)
  robot = bridge.robot_geoms(model)
  rows, bodies, local, world = [], [], [], []
  for i in range(d.ncon):
    c = d.contact[i]
    g = c.geom1 if robot[c.geom1] else c.geom2
    if robot[c.geom1] == robot[c.geom2]:
      continue
    b = int(model.geom_bodyid[g])
    jp = np.zeros((3, model.nv))
    mujoco.mj_jac(model, d, jp, None, c.pos, b)
    rows.append(jp)
    bodies.append(b)
    local.append(d.xmat[b].reshape(3, 3).T @ (c.pos - d.xpos[b]))
    world.append(c.pos.copy())
  J = np.concatenate(rows) if rows else np.zeros((0, model.nv))
  _, s, vt = np.linalg.svd(J, full_matrices=True)
  rank = int(np.sum(s > 1e-9 * max(s.max(initial=0.0), 1.0)))
  jc = np.zeros((3, model.nv))
  mujoco.mj_jacSubtreeCom(model, d, jc, bridge.root_body(model))
  return PushBasis(null=vt[rank:].T, com_jac=jc, contact_body=np.array(bodies, int),
                   contact_local=np.array(local).reshape(-1, 3), contact_world=np.array(world).reshape(-1, 3))


def contact_slide(basis: PushBasis, data) -> jax.Array:
  """``()`` the largest displacement [m] of the start's contact points (``basis``) in ``data``'s kinematics."""
  body = jnp.asarray(basis.contact_body)
  local = jnp.asarray(basis.contact_local, data.xpos.dtype)
  pts = data.xpos[body] + jnp.einsum("pij,pj->pi", data.xmat[body], local)
  return jnp.max(jnp.linalg.norm(pts - jnp.asarray(basis.contact_world, pts.dtype), axis=-1), initial=0.0)


def sample_pushes(key: jax.Array, basis: PushBasis, n: int, max_com_speed: float = 1.0,
                  joint_velocity_limits: Optional[np.ndarray] = None,
                  actuated_dofs: Optional[np.ndarray] = None, min_com_speed: float = 0.0,
                  redraws: int = 31) -> jax.Array:
  """``(n, nv)`` random generalized velocities that keep the contact points still.

  Each is a Gaussian combination of the null-space basis, scaled to a CoM speed
  drawn uniformly in ``[min_com_speed, max_com_speed]`` [m/s], then shrunk (if
  needed) so that no actuated joint exceeds its velocity limit [rad/s]. A push
  that the shrinking takes below ``min_com_speed`` is redrawn in a new direction
  (same drawn speed), up to ``redraws`` times; if none reaches ``min_com_speed``
  the fastest is kept (so, rarely, a push ends below it). Pushes that need no
  redraw do not depend on ``redraws``.
  """
  if not 0.0 <= min_com_speed <= max_com_speed:
    raise ValueError(f"need 0 <= min_com_speed <= max_com_speed, got {min_com_speed} and {max_com_speed}")
  k1, k2 = jax.random.split(key)
  null = jnp.asarray(basis.null)
  com_jac = jnp.asarray(basis.com_jac)
  speed = jax.random.uniform(k2, (n, 1), null.dtype, min_com_speed, max_com_speed)
  limited = joint_velocity_limits is not None and actuated_dofs is not None
  lim = jnp.asarray(joint_velocity_limits, null.dtype) if limited else None

  def draw(k):
    v = jax.random.normal(k, (n, null.shape[1]), null.dtype) @ null.T
    v = v * speed / jnp.maximum(jnp.linalg.norm(v @ com_jac.T, axis=-1, keepdims=True), 1e-12)
    if limited:
      v = v / jnp.maximum(jnp.max(jnp.abs(v[:, actuated_dofs]) / lim, axis=-1, keepdims=True), 1.0)
    return v

  v = draw(k1)
  if limited and min_com_speed > 0 and redraws > 0:
    # Candidate 0 is the first draw, so the pushes it serves are unchanged.
    cand = jnp.concatenate([v[None], jax.vmap(draw)(jax.random.split(jax.random.fold_in(k1, 1), redraws))])
    got = jnp.linalg.norm(cand @ com_jac.T, axis=-1)  # (1 + redraws, n)
    reach = got >= min_com_speed * (1 - 1e-9)
    pick = jnp.where(jnp.any(reach, 0), jnp.argmax(reach, 0), jnp.argmax(got, 0))
    v = jnp.take_along_axis(cand, pick[None, :, None], 0)[0]
  return v


class Trajectory(NamedTuple):
  """What :func:`make_rollout` records, leading dims ``(n, T)`` (env, step after the push).

  Attributes:
    time: ``(T,)`` simulated time of each record [s] (record 0: the pushed start).
    state: the :class:`capjax.CentroidalState` of each record.
    n_dropped: ``(n, T)`` int32 active contacts beyond the capacity.
    base_height: ``(n, T)`` height of the root body [m].
    slide: ``(n, T)`` largest displacement of the initial contact points [m].
    speed: ``(n, T)`` norm of the generalized velocity ``qvel`` (m/s and rad/s mixed,
      as the paper's ``||v||``), or ``None`` (hand-made trajectories).
  """

  time: jax.Array
  state: CentroidalState
  n_dropped: jax.Array
  base_height: jax.Array
  slide: jax.Array
  speed: Optional[jax.Array] = None


def make_rollout(model: mujoco.MjModel, n_steps: int, *, controller: Optional[Controller] = None,
                 max_contacts: int = 12, record_every: int = 1, margin: float = bridge.DEFAULT_MARGIN,
                 qpos0: Optional[np.ndarray] = None) -> Callable[[jax.Array], Trajectory]:
  """A jitted ``run(qvel0 (n, nv)) -> Trajectory`` for one scene (compile once, call often).

  Starts every environment at ``qpos0`` (default keyframe 0) with velocity
  ``qvel0[i]``, applies ``controller`` (default :func:`pd_controller`) towards
  ``qpos0`` every step for ``n_steps`` steps of ``model.opt.timestep``, and records
  every ``record_every`` steps: record ``k`` is the state at time ``k * record_every
  * timestep`` (record 0: the pushed start), for every ``k * record_every <
  n_steps``, i.e. ``T = ceil(n_steps / record_every)`` records (the simulation runs
  ``T * record_every`` steps). The records are the only output, so memory grows
  with ``T``, not with ``n_steps``.

  Args:
    model: a scene (:func:`capjax.mjx.load_scene`); its keyframe 0 is the default start.
    n_steps: simulated steps after the push.
    controller: see :data:`Controller`.
    max_contacts: contact capacity ``K`` of the recorded states (static).
    record_every: record stride [steps].
    margin: contacts with ``dist <= margin`` [m] are active.
    qpos0: ``(nq,)`` start and posture target (default keyframe 0).
  """
  if n_steps < 1 or record_every < 1:
    raise ValueError(f"n_steps and record_every must be >= 1, got {n_steps} and {record_every}")
  controller = pd_controller() if controller is None else controller
  q0 = np.asarray(model.key_qpos[0] if qpos0 is None else qpos0)
  basis = push_basis(model, q0)
  mx = mjx.put_model(model)
  template = mjx.make_data(mx)
  root = bridge.root_body(model)
  target = jnp.asarray(q0)

  def record(d):
    state, dropped = bridge.centroidal_state(mx, d, max_contacts=max_contacts, margin=margin, return_dropped=True)
    return state, dropped, d.xpos[root, 2], contact_slide(basis, d)

  def step(d):
    # One-step-old qfrc_bias (from the previous step's forward pass) is what a real
    # controller would have too; it also saves a second compiled forward pass.
    return mjx.step(mx, d.replace(ctrl=controller(mx, d, target)))

  n_records = -(-int(n_steps) // int(record_every))  # ceil: records at k * record_every < n_steps

  def one(qvel0):
    d0 = template.replace(qpos=target, qvel=qvel0)
    # the scan carries the block's record; it starts as zeros of the record's structure
    shapes = jax.eval_shape(lambda d: (*record(d), jnp.linalg.norm(d.qvel)), d0)
    empty = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)

    def substep(carry, i):
      d, rec = carry
      speed = jnp.linalg.norm(d.qvel)
      d = step(d)
      # mjx.step computes kinematics, velocities and contacts at the positions it starts
      # from and only then integrates: everything but qpos / qvel describes the state at
      # the start of the step, which is what is recorded (with the speed from before it).
      # Only the block's first step is kept; extracting the state costs little next to
      # the step, and this way a single copy of mjx.step is compiled.
      rec = jax.tree_util.tree_map(lambda new, old: jnp.where(i == 0, new, old), (*record(d), speed), rec)
      return (d, rec), None

    def block(d, _):
      (d, rec), _ = jax.lax.scan(substep, (d, empty), jnp.arange(record_every))
      return d, rec

    _, recs = jax.lax.scan(block, d0, None, length=n_records)
    return recs

  @jax.jit
  def run(qvel0: jax.Array) -> Trajectory:
    state, dropped, height, slide, speed = jax.vmap(one)(qvel0)
    times = jnp.arange(n_records, dtype=qvel0.dtype) * (record_every * float(model.opt.timestep))
    return Trajectory(time=times, state=state, n_dropped=dropped, base_height=height, slide=slide, speed=speed)

  return run


class Labels(NamedTuple):
  """What :func:`label_rollout` returns.

  Attributes:
    result: the engine's :class:`capjax.Result` of every record, ``(n, T)``;
      ``result.margin`` is the capjax margin over time.
    fell: ``(n,)`` bool, the simulated outcome (see :func:`label_rollout`).
    fall_time: ``(n,)`` time of the fall [s] (``inf`` if none): the first record
      meeting the fall criterion, so it is known to the record stride.
    fall_cause: ``(n,)`` int8 bit set of what made the fall: :data:`FALL_SLIDE`
      (a contact point slid), :data:`FALL_HEIGHT` (the base dropped),
      :data:`FALL_DIVERGED` (non-finite simulation state); several bits when they
      happened at the same record; 0 without a fall.
    capturable_at_push: ``(n,)`` bool, the engine's verdict on the pushed start (record 0).
    settled: ``(n,)`` bool: no fall, and the generalized speed at the last record was
      below ``settle_speed`` (the paper's stop criterion); ``False`` where the
      trajectory has no ``speed``. A non-fall that has not settled may still fall
      later than the simulated horizon.
    lead_time: ``(n,)`` how long before the fall the margin went and stayed <= 0 [s],
      i.e. the state went and stayed not capturable (``nan`` without a fall; 0 if it
      never warned).
    height_lead_time: ``(n,)`` the same for the CoM-height heuristic [s].
    cp_margin: ``region -> (n, T)`` the capture-point margins [m] (region one of
      :data:`capjax.baselines.REGIONS`), positive inside; ``nan`` at records not
      computed (all but record 0 with ``baselines="push"``); empty with
      ``baselines="none"``.
    cp_lead_time: ``region -> (n,)`` lead time of ``cp_margin <= 0`` [s], like
      ``lead_time`` (only with ``baselines="all"``).
  """

  result: capjax.Result
  fell: jax.Array
  fall_time: jax.Array
  fall_cause: jax.Array
  capturable_at_push: jax.Array
  settled: jax.Array
  lead_time: jax.Array
  height_lead_time: jax.Array
  cp_margin: Dict[str, jax.Array]
  cp_lead_time: Dict[str, jax.Array]


#: Bits of :attr:`Labels.fall_cause`.
FALL_SLIDE, FALL_HEIGHT, FALL_DIVERGED = 1, 2, 4

#: The ``baselines`` choices of :func:`label_rollout`.
BASELINE_MODES = ("all", "push", "none")


def _lead(warn, fall_idx, times):
  """Lead time of a predictor whose warning ``warn (n, T)`` must hold from its onset to the fall."""
  t = warn.shape[-1]
  idx = jnp.arange(t)
  before = idx[None, :] <= fall_idx[:, None]
  # onset: the first index after which the warning holds at every step up to the fall
  bad_after = jnp.where(before & ~warn, idx[None, :], -1).max(axis=-1)
  onset = bad_after + 1
  lead = jnp.where(onset <= fall_idx, times[jnp.clip(fall_idx, 0, t - 1)] - times[jnp.clip(onset, 0, t - 1)], 0.0)
  return lead


def baseline_margins(state: CentroidalState, regions: Sequence[str] = cp_baselines.REGIONS,
                     gravity=(0.0, 0.0, -9.81)) -> Dict[str, jax.Array]:
  """``region -> (...)`` capture-point margins [m] of states with any leading dims.

  :func:`capjax.capture_point_margin` (CoM height over the mean height of the
  active contacts) for each region of :data:`capjax.baselines.REGIONS`; the
  support polygon is computed afresh for every state (the contacts move and
  break during a rollout).
  """
  return {r: cp_baselines.capture_point_margin(state.com, state.com_vel, state.contacts, r, gravity) for r in regions}


def label_rollout(traj: Trajectory, *, slide_limit: float = 0.1, min_base_height: float = 0.5,
                  height_drop: float = 0.1, settle_speed: float = 0.01, baselines: str = "all",
                  config: Config = Config(), result: Optional[capjax.Result] = None,
                  cp_margin: Optional[Dict[str, jax.Array]] = None) -> Labels:
  """Labels a :class:`Trajectory` with the engine, the baselines and the simulated outcome.

  **Fall criterion.** A rollout fell at the first record where a contact point of
  the start has moved more than ``slide_limit`` from where it was (the paper's
  10 cm), or the root body (pelvis) is below ``min_base_height``, or the
  simulation state is not finite. The paper's other criterion, the controller's
  QP becoming infeasible, has no counterpart in the PD controller (it always
  returns a torque); the base height stands in for "the controller could not hold
  the robot up". The robot is not stopped after a fall; records after it are
  still labelled.

  **Lead time** of a predictor: the time from the onset of its last warning
  streak up to the fall record (the warning then holds at every record from the
  onset to the fall), 0 if it was not warning at the fall. The engine warns where
  the state is not capturable (margin <= 0, except a capturable state at rest);
  the height heuristic where the CoM is more than ``height_drop`` below its
  start; a capture-point margin where it is <= 0.

  Args:
    traj: from :func:`make_rollout`, leading dims ``(n, T)``.
    slide_limit: a contact point moving farther than this [m] is a fall.
    min_base_height: the base below this height [m] is a fall.
    height_drop: the heuristic warns once the CoM is this much [m] below its start.
    settle_speed: :attr:`Labels.settled` threshold on ``||qvel||`` at the last record.
    baselines: the capture-point margins: at ``"all"`` records (the support
      polygon costs about twice the engine per state), at the ``"push"`` record
      only, or ``"none"``.
    config: engine settings.
    result: the engine's result on ``traj.state`` if already computed (e.g. in
      chunks); skips the engine call.
    cp_margin: likewise, precomputed ``region -> (n, T)`` baseline margins
      (``nan`` where not computed); skips the baseline calls.

  Returns:
    :class:`Labels`. Pure JAX: it runs under ``jax.jit`` (``baselines`` static).
  """
  if baselines not in BASELINE_MODES:
    raise ValueError(f"baselines must be one of {BASELINE_MODES}, got {baselines!r}")
  res = capjax.capturability(traj.state, config=config) if result is None else result
  n, t = traj.slide.shape
  diverged = ~(jnp.isfinite(traj.base_height) & jnp.isfinite(traj.slide)
               & jnp.all(jnp.isfinite(traj.state.com) & jnp.isfinite(traj.state.com_vel), axis=-1))
  slid = traj.slide > slide_limit
  low = traj.base_height < min_base_height
  fallen = slid | low | diverged
  fell = jnp.any(fallen, axis=-1)
  fall_idx = jnp.where(fell, jnp.argmax(fallen, axis=-1), t - 1)
  at_fall = lambda x: jnp.take_along_axis(x, fall_idx[:, None], axis=-1)[:, 0]
  cause = (FALL_SLIDE * at_fall(slid) + FALL_HEIGHT * at_fall(low) + FALL_DIVERGED * at_fall(diverged))
  cause = jnp.where(fell, cause, 0).astype(jnp.int8)
  fall_time = jnp.where(fell, traj.time[fall_idx], jnp.inf)
  nan = jnp.full(fell.shape, jnp.nan, traj.time.dtype)
  if traj.speed is None:
    settled = jnp.zeros(fell.shape, bool)
  else:
    settled = ~fell & (traj.speed[:, -1] < settle_speed)
  # "margin <= 0", except that a capturable state at rest (margin exactly 0, status
  # ZERO_VELOCITY) is no warning.
  warn_engine = ~res.capturable
  com_z = traj.state.com[..., 2]
  warn_height = com_z < com_z[:, :1] - height_drop
  lead = jnp.where(fell, _lead(warn_engine, fall_idx, traj.time), nan)
  height_lead = jnp.where(fell, _lead(warn_height, fall_idx, traj.time), nan)

  if cp_margin is None:
    cp_margin = {}
    if baselines == "all":
      cp_margin = baseline_margins(traj.state)
    elif baselines == "push":
      first = jax.tree_util.tree_map(lambda x: x[:, :1], traj.state)
      cp_margin = {r: jnp.full((n, t), jnp.nan, m.dtype).at[:, :1].set(m)
                   for r, m in baseline_margins(first).items()}
  cp_lead = {}
  if baselines == "all":
    cp_lead = {r: jnp.where(fell, _lead(m <= 0, fall_idx, traj.time), nan) for r, m in cp_margin.items()}
  return Labels(result=res, fell=fell, fall_time=fall_time, fall_cause=cause, capturable_at_push=res.capturable[:, 0],
                settled=settled, lead_time=lead, height_lead_time=height_lead, cp_margin=cp_margin,
                cp_lead_time=cp_lead)
