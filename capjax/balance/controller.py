"""The paper's balance controller (Appendix D): task-space inverse dynamics as one QP.

Per control step, for the robot state ``(q, v)`` with ``K`` contact points held
fixed, the QP (30) of the paper over ``(dv, f, tau)`` is

    minimize    w_com ||ddc - ddc_des||^2 + ||ddq_j - ddq_j_des||^2
    subject to  J dv = -dJ v                        (rigid contacts, full rank per body)
                M dv + h = J' f + S' tau            (floating-base dynamics)
                f = G lambda, lambda >= 0           (the predictor's 4-generator cones)
                -tau_max <= tau <= tau_max
                dv_min <= ddq_j <= dv_max           (from joint position and velocity limits)

with ``ddc_des = -dc / dt_com`` (stop the CoM in one step of ``dt_com = 1 ms``,
``w_com = 1e3``) and ``ddq_j_des = kp (q_j0 - q_j) - kd dq_j`` (``kp = 30``,
``kd = 2 sqrt(kp)``). Two substitutions make it small: the torques are the
actuated rows of the dynamics, ``tau = M_a dv + h_a - (J' G)_a lambda``, so
only the 6 unactuated rows stay as equalities, and the CoM acceleration is
Newton's law ``ddc = g + sum(f) / m`` (the base's translational rows, exactly).
The unknowns are ``x = (dv, lambda / (m |g|))``.

The three variants of Sec. V-A are one :class:`Variant` each: the standard
controller, one whose CoM task also pulls the CoM back onto the line of its
initial velocity, and one whose joint-acceleration bounds use a larger
deceleration (``ddq_max = 30`` instead of 10 rad/s^2). The analysis of
Sec. V-D adds variants without torque, position or velocity limits and with the
predictor's simplifications as constraints (:data:`ANALYSIS_VARIANTS`).

The dynamics terms come from MJX's smooth pipeline (``kinematics``, ``com_pos``,
``crb``, ``com_vel``, ``rne``): the mass matrix includes the joints' armature,
``h`` is ``qfrc_bias`` (gravity, Coriolis, centrifugal), joint damping and
MuJoCo's soft contacts play no part: the contacts are the controller's rigid ones.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax.scipy.spatial.transform import Rotation
from mujoco import mjx

from capjax import cones
from capjax.balance import qp as qp_lib
from capjax.types import make_contacts


@dataclasses.dataclass(frozen=True)
class Variant:
  """One controller: the paper's three of Sec. V-A, and the analysis variants of Sec. V-D.

  The first three fields make the controllers whose best is the ground truth
  (:data:`VARIANTS`). The others drop whole-body limits that the predictor
  neglects, or add the predictor's own simplifications (:data:`ANALYSIS_VARIANTS`).

  Attributes:
    name: label in reports.
    ddq_max: deceleration [rad/s^2] that turns position bounds into acceleration bounds.
    straight_line: also pull the CoM back onto the line of its initial velocity (a cost task).
    torque_limits: bound the joint torques by ``tau_max``.
    position_limits: bound the joint accelerations so each joint can stop before its range ends.
    velocity_limits: bound the joint accelerations so the joint velocities stay under ``dq_max``.
    zero_angular_momentum: hold the centroidal angular momentum constant (``sum (p_k - c) x f_k = 0``,
      three equality rows) and start the trial with none (:func:`zero_angular_momentum_velocity`).
      Needs the QP's centroidal rows (``centroidal_rows=True``).
    straight_path: keep the CoM acceleration parallel to the initial CoM velocity (two equality rows),
      so the CoM moves on a straight line, as the predictor assumes. Needs the centroidal rows.
  """

  name: str = "standard"
  ddq_max: float = 10.0
  straight_line: bool = False
  torque_limits: bool = True
  position_limits: bool = True
  velocity_limits: bool = True
  zero_angular_momentum: bool = False
  straight_path: bool = False

  @property
  def needs_centroidal_rows(self) -> bool:
    return self.zero_angular_momentum or self.straight_path

  def params(self) -> "VariantParams":
    """The variant as numbers, for one compiled controller that serves all variants."""
    f = lambda b: jnp.asarray(float(b))
    return VariantParams(ddq_max=jnp.asarray(self.ddq_max), line=f(self.straight_line),
                         torque_limits=f(self.torque_limits), position_limits=f(self.position_limits),
                         velocity_limits=f(self.velocity_limits), zero_angular_momentum=f(self.zero_angular_momentum),
                         straight_path=f(self.straight_path))


class VariantParams(NamedTuple):
  """A :class:`Variant` as arrays: ``ddq_max`` [rad/s^2], and each switch as 1.0 (on) or 0.0 (off)."""

  ddq_max: jax.Array
  line: jax.Array
  torque_limits: jax.Array
  position_limits: jax.Array
  velocity_limits: jax.Array
  zero_angular_momentum: jax.Array
  straight_path: jax.Array


#: The paper's three controllers, tried in this order (the ground truth is the best of them).
VARIANTS = (Variant("standard", 10.0, False), Variant("straight_line", 10.0, True),
            Variant("large_deceleration", 30.0, False))

#: The controllers of the paper's analysis of false predictions (Sec. V-D, Figs. 5 and 6), each run alone:
#: the standard one, five without whole-body limits, two with the predictor's centroidal simplifications.
ANALYSIS_VARIANTS = (
    Variant("standard"),
    Variant("no_torque_limits", torque_limits=False),
    Variant("no_position_limits", position_limits=False),
    Variant("no_position_torque_limits", position_limits=False, torque_limits=False),
    Variant("no_position_velocity_limits", position_limits=False, velocity_limits=False),
    Variant("no_limits", position_limits=False, velocity_limits=False, torque_limits=False),
    Variant("zero_angular_momentum", zero_angular_momentum=True),
    Variant("straight_path", straight_path=True),
)

#: A bound that never binds, for a switched-off limit (finite: ADMM's certificates multiply bounds by multipliers).
_NO_BOUND = 1e6


@dataclasses.dataclass(frozen=True)
class Gains:
  """Task gains and weights of Appendix D (defaults are the paper's).

  Attributes:
    dt_com: the CoM task asks for zero CoM velocity after ``dt_com`` [s] (``k_d^com = 1 / dt_com``).
    w_com: weight of the CoM task relative to the posture task.
    kp: posture stiffness [1/s^2]; the damping is ``2 sqrt(kp)``.
    kp_line: stiffness [1/s^2] pulling the CoM onto its initial line (straight-line variant).
    kp_contact, kd_contact: drift correction of the rigid contacts [1/s^2, 1/s]:
      ``J dv = -dJ v - kp (p - p0) - kd J v``; the paper's form is 0, 0; small
      values keep the integration's drift from accumulating and change nothing else.
    w_force: Tikhonov weight on the normalized generator coefficients; it makes
      the QP strictly convex (a unique force distribution), as TSID solvers do.
  """

  dt_com: float = 1e-3
  w_com: float = 1e3
  kp: float = 30.0
  kp_line: float = 100.0
  kp_contact: float = 100.0
  kd_contact: float = 20.0
  w_force: float = 1e-6


class Robot(NamedTuple):
  """Static description of the robot and its contacts, for one scene (numpy, static under ``jit``).

  Attributes:
    contact_body: ``(K,)`` body id of each contact point.
    contact_local: ``(K, 3)`` the point in its body's frame [m].
    generators: ``(K, 4, 3)`` world cone generators (the predictor's, :func:`capjax.cones.generators`).
    normals: ``(K, 3)`` world surface normals; mu: friction coefficient.
    tau_max: ``(nu,)`` torque limits [Nm]; q_min, q_max: ``(nu,)`` joint ranges [rad];
    dq_max: ``(nu,)`` joint velocity limits [rad/s].
    mass: the robot's total mass [kg] (its own bodies, not the scene's); gravity: ``(3,)`` [m/s^2].
    root: id of the free-floating base body.
  """

  contact_body: np.ndarray
  contact_local: np.ndarray
  generators: np.ndarray
  normals: np.ndarray
  mu: float
  tau_max: np.ndarray
  q_min: np.ndarray
  q_max: np.ndarray
  dq_max: np.ndarray
  mass: float
  gravity: np.ndarray
  root: int


def make_robot(model: mujoco.MjModel, contact_body, contact_local, normals, mu: float = 0.5) -> Robot:
  """Builds a :class:`Robot` from a MuJoCo model with one free joint and one motor per hinge.

  Args:
    model: the scene's ``MjModel``.
    contact_body: ``(K,)`` body ids; contact_local: ``(K, 3)`` points in body frames;
    normals: ``(K, 3)`` world surface normals; mu: friction coefficient.
  """
  from capjax.mjx.scenes import joint_velocity_limits  # the robot's velocity limits live with the scenes
  free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
  if len(free) != 1 or model.jnt_dofadr[free[0]] != 0:
    raise ValueError("the robot needs exactly one free joint, first in qvel")
  if model.nu != model.nv - 6:
    raise ValueError(f"expected one actuator per hinge joint ({model.nv - 6}), got {model.nu}")
  hinge = model.actuator_trnid[:, 0]
  if not np.all(model.jnt_dofadr[hinge] == 6 + np.arange(model.nu)) or not np.allclose(model.actuator_gear[:, 0], 1):
    raise ValueError("actuators must drive the hinges in dof order with gear 1")
  # The robot's mass is its own tree's: a scene's static bodies (a wall, the
  # blocks under tilted feet) have masses too, but no part in the dynamics.
  root = int(model.jnt_bodyid[free[0]])
  normals = np.asarray(normals, float)
  gen = np.asarray(cones.generators(make_contacts(jnp.asarray(np.asarray(contact_local, float)),
                                                  jnp.asarray(normals), mu)))
  lo, hi = model.actuator_forcerange[:, 0], model.actuator_forcerange[:, 1]
  return Robot(contact_body=np.asarray(contact_body, np.int32), contact_local=np.asarray(contact_local, float),
               generators=gen, normals=normals, mu=float(mu), tau_max=np.minimum(-lo, hi),
               q_min=model.jnt_range[hinge, 0].copy(), q_max=model.jnt_range[hinge, 1].copy(),
               dq_max=joint_velocity_limits(model), mass=float(model.body_subtreemass[root]),
               gravity=model.opt.gravity.copy(), root=root)


class Terms(NamedTuple):
  """Dynamics terms at one state (one robot; batched under ``vmap``).

  Attributes:
    M: ``(nv, nv)`` mass matrix; h: ``(nv,)`` bias forces ``qfrc_bias``.
    J: ``(3K, nv)`` contact-point Jacobian; dJv: ``(3K,)`` its drift ``dJ v``.
    points: ``(K, 3)`` world contact points [m].
    com, com_vel: ``(3,)`` centre of mass and its velocity.
  """

  M: jax.Array
  h: jax.Array
  J: jax.Array
  dJv: jax.Array
  points: jax.Array
  com: jax.Array
  com_vel: jax.Array


def _quat_mul(a, b):
  w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
  return jnp.concatenate([jnp.array([w1 * w2 - v1 @ v2]), w1 * v2 + w2 * v1 + jnp.cross(v1, v2)])


def integrate_qpos(qpos, qvel, dt):
  """``qpos`` advanced by ``qvel`` for ``dt`` (free joint first: world linear, local angular velocity)."""
  w = qvel[3:6] * dt
  angle = jnp.sqrt(w @ w + 1e-300)
  half = 0.5 * angle
  # sin(x) / x without a 0 / 0 at rest
  s = jnp.where(angle > 1e-8, jnp.sin(half) / angle, 0.5 - angle * angle / 48.0)
  quat = _quat_mul(qpos[3:7], jnp.concatenate([jnp.cos(half)[None], s * w]))
  quat = quat / jnp.linalg.norm(quat)
  return jnp.concatenate([qpos[:3] + dt * qvel[:3], quat, qpos[7:] + dt * qvel[6:]])


def dynamics_terms(m: mjx.Model, template: mjx.Data, robot: Robot, qpos, qvel) -> Terms:
  """:class:`Terms` at ``(qpos (nq,), qvel (nv,))`` from MJX's smooth pipeline."""
  body = jnp.asarray(robot.contact_body)
  local = jnp.asarray(robot.contact_local)

  def kin(q):
    d = mjx.kinematics(m, template.replace(qpos=q, qvel=qvel))
    return d, d.xpos[body] + jnp.einsum("kij,kj->ki", d.xmat[body], local)

  d, points = kin(qpos)
  d = mjx.com_pos(m, d)
  d = mjx.crb(m, d)
  d = mjx.com_vel(m, d)
  d = mjx.rne(m, d)
  M = mjx.full_m(m, d)
  J = jax.vmap(lambda p, b: mjx.jac(m, d, p, b)[0].T)(points, body).reshape(-1, m.nv)
  # dJ v: the points' acceleration along the motion with zero joint acceleration,
  # which is the curve q(e) = integrate(q, v, e) (constant v in MuJoCo's coordinates).
  pos = lambda e: kin(integrate_qpos(qpos, qvel, e))[1]
  vel = lambda e: jax.jvp(pos, (e,), (jnp.ones_like(e),))[1]
  _, acc = jax.jvp(vel, (jnp.zeros((), qpos.dtype),), (jnp.ones((), qpos.dtype),))
  com_vel = (M[:3] @ qvel) / robot.mass
  return Terms(M=M, h=d.qfrc_bias, J=J, dJv=acc.reshape(-1), points=points, com=d.subtree_com[robot.root],
               com_vel=com_vel)


def acceleration_bounds(q, dq, robot: Robot, ddq_max: float, dt: float, position_limits=1.0, velocity_limits=1.0):
  """Joint-acceleration bounds ``(lo, hi)`` that keep position and velocity limits reachable.

  After one semi-implicit Euler step of ``dt`` the joint velocity must let the
  joint stop before its position limit with deceleration ``ddq_max`` (eq. 15
  one step ahead: ``dq' <= sqrt(2 ddq_max (q_max - q - dt dq'))``, solved for
  ``dq'``) and stay within its velocity limit. ``position_limits`` and
  ``velocity_limits`` (1.0 or 0.0) switch either bound off (analysis variants);
  with both off the accelerations are unbounded.
  """
  A = ddq_max

  def top(x):
    x = jnp.maximum(x, 0.0)
    return -A * dt + jnp.sqrt(A * A * dt * dt + 2.0 * A * x)

  free = jnp.full_like(q, _NO_BOUND * dt)  # a velocity bound that never binds
  pos_hi = jnp.where(position_limits > 0.5, top(robot.q_max - q), free)
  pos_lo = jnp.where(position_limits > 0.5, top(q - robot.q_min), free)
  vel = jnp.where(velocity_limits > 0.5, jnp.asarray(robot.dq_max, q.dtype), free)
  v_hi = jnp.minimum(pos_hi, vel)
  v_lo = jnp.maximum(-pos_lo, -vel)
  return (v_lo - dq) / dt, (v_hi - dq) / dt


def centroidal_momentum_matrix(M, qpos, com):
  """``(3, nv)``: the map from ``qvel`` to the robot's angular momentum about its CoM, world frame.

  The free joint's rows of ``M v`` are the whole robot's momentum conjugate to
  the base's motion: world linear momentum ``p = M[:3] v`` and the angular
  momentum about the base's origin in the base's frame, ``M[3:6] v``. So
  ``L_c = R_base M[3:6] v - (c - x_base) x p``.
  """
  R = Rotation.from_quat(jnp.roll(qpos[3:7], -1)).as_matrix()  # MuJoCo's quaternions are scalar-first
  r = com - qpos[:3]
  skew = jnp.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]], M.dtype)
  return R @ M[3:6] - skew @ M[:3]


def centroidal_angular_momentum(M, qpos, qvel, com):
  """``(3,)`` the robot's angular momentum about its CoM, world frame [kg m^2/s]."""
  return centroidal_momentum_matrix(M, qpos, com) @ qvel


def zero_angular_momentum_velocity(terms: "Terms", qpos, qvel, robot: Robot):
  """``(nv,)`` the velocity nearest ``qvel`` in the metric of ``M`` with the same CoM velocity, the contact
  points still at rest, and no centroidal angular momentum.

  The paper's zero-angular-momentum controller needs it (Sec. V-D: "we had to
  enforce zero angular momentum at the beginning, to allow the robot to come to
  a stop"). The capjax label of the state is unchanged: it reads only the CoM,
  its velocity and the contacts.
  """
  A_L = centroidal_momentum_matrix(terms.M, qpos, terms.com)
  J_c, _ = contact_constraints(terms.J, jnp.zeros(terms.J.shape[0], qvel.dtype), terms.points, robot)
  C = jnp.concatenate([J_c, A_L, terms.M[:3]])  # rigid contacts, angular momentum, linear momentum
  residual = jnp.concatenate([J_c @ qvel, A_L @ qvel, jnp.zeros(3, qvel.dtype)])  # keep J v and p as they are
  Minv_Ct = jnp.linalg.solve(terms.M, C.T)
  return qvel - Minv_Ct @ jnp.linalg.solve(C @ Minv_Ct, residual)


def _orthogonal_pair(d):
  # Two unit vectors orthogonal to the unit vector d and to each other
  # (the axis least aligned with d, crossed twice); d = 0 gives two of the axes.
  axis = jnp.eye(3, dtype=d.dtype)[jnp.argmin(jnp.abs(d))]
  e1 = jnp.cross(d, axis)
  n1 = jnp.linalg.norm(e1)
  e1 = jnp.where(n1 > 1e-9, e1 / jnp.maximum(n1, 1e-9), jnp.eye(3, dtype=d.dtype)[0])
  e2 = jnp.cross(d, e1)
  n2 = jnp.linalg.norm(e2)
  e2 = jnp.where(n2 > 1e-9, e2 / jnp.maximum(n2, 1e-9), jnp.eye(3, dtype=d.dtype)[1])
  return jnp.stack([e1, e2])


class Reference(NamedTuple):
  """Per-state targets fixed at the start of a trial.

  Attributes:
    q_posture: ``(nu,)`` the initial joint posture ``q_j0``.
    points0: ``(K, 3)`` the initial contact points (the drift correction's anchors).
    com0: ``(3,)`` initial CoM; line: ``(3,)`` unit direction of its initial velocity.
  """

  q_posture: jax.Array
  points0: jax.Array
  com0: jax.Array
  line: jax.Array


class Command(NamedTuple):
  """One control step's output.

  Attributes:
    dv: ``(nv,)`` generalized acceleration; tau: ``(nu,)`` torques [Nm];
    forces: ``(K, 3)`` contact forces [N]; solution: the :class:`capjax.balance.qp.QPSolution`.
  """

  dv: jax.Array
  tau: jax.Array
  forces: jax.Array
  solution: qp_lib.QPSolution


def force_map(robot: Robot) -> np.ndarray:
  """``(3K, 4K)``: the stacked contact forces ``f = force_map @ lam`` of the normalized unknowns ``lam``.

  Block diagonal: contact ``k``'s 4 generators times ``m |g|`` (the unknowns are
  ``lambda / (m |g|)``, O(1) for the QP's scaling). A constant of the robot.
  """
  mg = robot.mass * float(np.linalg.norm(robot.gravity))
  K = robot.generators.shape[0]
  out = np.zeros((3 * K, 4 * K))
  for k in range(K):
    out[3 * k:3 * k + 3, 4 * k:4 * k + 4] = mg * robot.generators[k].T
  return out


def contact_groups(robot: Robot) -> Tuple[Tuple[int, ...], ...]:
  """The contact points grouped by body: a tuple of index tuples, in body order of first appearance."""
  groups = {}
  for k, b in enumerate(np.asarray(robot.contact_body).tolist()):
    groups.setdefault(b, []).append(k)
  return tuple(tuple(g) for g in groups.values())


def _rigid_rows(n_points: int) -> int:
  # A body with 3 or more contact points (a sole) is held by its 6 rigid-body
  # rows; 1 or 2 points (a hand) keep their 3 rows each.
  return 6 if n_points >= 3 else 3 * n_points


def contact_constraints(J, rhs, points, robot: Robot):
  """The rigid-contact equalities ``J dv = rhs`` with one full-rank block per body.

  The 12 rows of a sole's 4 corners have rank 6: they are ``T`` times the
  sole's spatial acceleration, with ``T = [I, -[p_k - o]x]`` stacked. Kept as
  they are, any round-off in their right-hand side (the drift correction, the
  centripetal part of ``dJ v``) makes the equalities inconsistent: the QP is
  then infeasible in exact arithmetic and ADMM crawls. Each such body's rows
  are replaced by ``T^+ J dv = T^+ rhs``, the least-squares rigid motion of its
  points (exact where the points move rigidly, as they do).

  Args:
    J: ``(3K, nv)``; rhs: ``(3K,)``; points: ``(K, 3)`` world contact points.

  Returns:
    ``(A (r, nv), b (r,))`` with ``r`` from :func:`contact_rows`.
  """
  rows, rhs_out = [], []
  for g in contact_groups(robot):
    idx = np.concatenate([np.arange(3 * k, 3 * k + 3) for k in g])
    Jg, bg = J[idx], rhs[idx]
    if _rigid_rows(len(g)) == 6:
      r = points[np.asarray(g)] - jnp.mean(points[np.asarray(g)], axis=0)
      skew = jnp.stack([jnp.stack([jnp.zeros_like(r[:, 0]), -r[:, 2], r[:, 1]], -1),
                        jnp.stack([r[:, 2], jnp.zeros_like(r[:, 0]), -r[:, 0]], -1),
                        jnp.stack([-r[:, 1], r[:, 0], jnp.zeros_like(r[:, 0])], -1)], -2)  # (k, 3, 3): [r]x
      eye = jnp.broadcast_to(jnp.eye(3, dtype=J.dtype), skew.shape)
      T = jnp.concatenate([eye, -skew], -1).reshape(-1, 6)  # v_k = v_o + w x r_k = v_o - [r_k]x w
      pinv = jnp.linalg.solve(T.T @ T, T.T)  # (6, 3k)
      Jg, bg = pinv @ Jg, pinv @ bg
    rows.append(Jg)
    rhs_out.append(bg)
  return jnp.concatenate(rows), jnp.concatenate(rhs_out)


def contact_rows(robot: Robot) -> int:
  """Number of rigid-contact equality rows of the QP (see :func:`contact_constraints`)."""
  return sum(_rigid_rows(len(g)) for g in contact_groups(robot))


def balance_qp(terms: Terms, qpos, qvel, ref: Reference, robot: Robot, variant, gains: Gains, dt: float,
               centroidal_rows: bool = False):
  """The QP ``(P, q, A, l, u)`` of one control step (see the module docstring).

  ``variant`` is a :class:`Variant` or its :meth:`Variant.params` (arrays: one
  compiled program then serves every variant). ``centroidal_rows`` (static)
  appends the 5 rows that the zero-angular-momentum and straight-path variants
  switch on (3 + 2; inactive inequalities for the other variants); without them
  those variants raise.
  """
  if isinstance(variant, Variant):
    if variant.needs_centroidal_rows and not centroidal_rows:
      raise ValueError(f"variant {variant.name!r} needs the QP's centroidal rows (centroidal_rows=True)")
    variant = variant.params()
  ddq_max, line = variant.ddq_max, variant.line
  nv = terms.M.shape[0]
  nu = nv - 6
  K = robot.contact_body.shape[0]
  dt_ = terms.M.dtype
  Gf = jnp.asarray(force_map(robot), dt_)
  JtG = terms.J.T @ Gf  # (nv, 4K)
  nl = 4 * K
  n = nv + nl
  zeros = lambda *s: jnp.zeros(s, dt_)

  # Cost: w_com ||Sf lam + g - ddc_des||^2 + ||dv_j - ddq_des||^2 + w_force ||lam||^2.
  Sf = jnp.sum(Gf.reshape(K, 3, nl), axis=0) / robot.mass  # ddc = g + Sf lam
  g = jnp.asarray(robot.gravity, dt_)
  ddc_des = -terms.com_vel / gains.dt_com
  off = terms.com - ref.com0
  ddc_des = ddc_des - line * gains.kp_line * (off - (off @ ref.line) * ref.line)
  kd = 2.0 * np.sqrt(gains.kp)
  ddq_des = gains.kp * (ref.q_posture - qpos[7:]) - kd * qvel[6:]
  P = zeros(n, n)
  P = P.at[nv:, nv:].set(2.0 * gains.w_com * Sf.T @ Sf + 2.0 * gains.w_force * jnp.eye(nl, dtype=dt_))
  P = P.at[6:nv, 6:nv].set(2.0 * jnp.eye(nu, dtype=dt_))
  # The base's 6 accelerations only enter through the constraints: a tiny
  # weight keeps P positive definite without changing the solution.
  P = P.at[:6, :6].set(2e-8 * jnp.eye(6, dtype=dt_))
  qv = zeros(n).at[nv:].set(2.0 * gains.w_com * Sf.T @ (g - ddc_des)).at[6:nv].set(-2.0 * ddq_des)

  # Equalities: rigid contacts (6 rows per sole, 3 per point contact) and the
  # unactuated dynamics (6 rows).
  drift = terms.points - ref.points0
  rhs_c = -terms.dJv - gains.kp_contact * drift.reshape(-1) - gains.kd_contact * (terms.J @ qvel)
  J_c, rhs_c = contact_constraints(terms.J, rhs_c, terms.points, robot)
  A_c = jnp.concatenate([J_c, zeros(J_c.shape[0], nl)], 1)
  A_b = jnp.concatenate([terms.M[:6], -JtG[:6]], 1)
  rhs_b = -terms.h[:6]
  # Inequalities: torques, generator coefficients, joint accelerations.
  A_t = jnp.concatenate([terms.M[6:], -JtG[6:]], 1)
  lo_q, hi_q = acceleration_bounds(qpos[7:], qvel[6:], robot, ddq_max, dt, variant.position_limits,
                                   variant.velocity_limits)
  tau_max = jnp.where(variant.torque_limits > 0.5, jnp.asarray(robot.tau_max, dt_), _NO_BOUND)
  A_l = jnp.concatenate([zeros(nl, nv), jnp.eye(nl, dtype=dt_)], 1)
  A_q = jnp.concatenate([zeros(nu, 6), jnp.eye(nu, dtype=dt_), zeros(nu, nl)], 1)
  blocks = [A_c, A_b, A_t, A_l, A_q]
  # A generator carries at most 20 m|g| (never active: the bound only keeps u finite).
  l = [rhs_c, rhs_b, -tau_max - terms.h[6:], zeros(nl), lo_q]
  u = [rhs_c, rhs_b, tau_max - terms.h[6:], zeros(nl) + 20.0, hi_q]
  if centroidal_rows:
    # Rate of the centroidal angular momentum, sum (p_k - c) x f_k (gravity
    # acts at the CoM), and the CoM acceleration across the initial line.
    lever = terms.points - terms.com
    Gk = jnp.swapaxes(Gf.reshape(K, 3, nl), 1, 2)  # (K, nl, 3): column j's force at contact k
    L_rate = jnp.sum(jnp.cross(lever[:, None, :], Gk), axis=0).T  # (3, nl)
    E = _orthogonal_pair(ref.line)  # (2, 3)
    blocks += [jnp.concatenate([zeros(3, nv), L_rate], 1), jnp.concatenate([zeros(2, nv), E @ Sf], 1)]
    on_L, on_s = variant.zero_angular_momentum > 0.5, variant.straight_path > 0.5
    l += [jnp.where(on_L, zeros(3), -_NO_BOUND), jnp.where(on_s, -E @ g, -_NO_BOUND)]
    u += [jnp.where(on_L, zeros(3), _NO_BOUND), jnp.where(on_s, -E @ g, _NO_BOUND)]
  return P, qv, jnp.concatenate(blocks), jnp.concatenate(l), jnp.concatenate(u)


def control(terms: Terms, qpos, qvel, ref: Reference, robot: Robot, variant=VARIANTS[0],
            gains: Gains = Gains(), dt: float = 1e-3, settings: qp_lib.QPSettings = qp_lib.QPSettings(),
            warm: qp_lib.QPSolution = None, centroidal_rows: bool = False) -> Command:
  """Solves one control step's QP and returns the :class:`Command`."""
  P, q, A, l, u = balance_qp(terms, qpos, qvel, ref, robot, variant, gains, dt, centroidal_rows)
  return command(terms, qp_lib.solve_qp(P, q, A, l, u, settings=settings, init=warm), robot)


def command(terms: Terms, sol: qp_lib.QPSolution, robot: Robot) -> Command:
  """The :class:`Command` of a solution of :func:`balance_qp` (one state)."""
  nv = terms.M.shape[0]
  K = robot.contact_body.shape[0]
  dv, lam = sol.x[:nv], sol.x[nv:]
  forces = (jnp.asarray(force_map(robot), dv.dtype) @ lam).reshape(K, 3)
  tau = terms.M[6:] @ dv + terms.h[6:] - terms.J[:, 6:].T @ forces.reshape(-1)
  return Command(dv=dv, tau=tau, forces=forces, solution=sol)


def bound_layout(robot: Robot, nv: int):
  """The rows of :func:`balance_qp`'s ``A`` that bound one unknown each (generator coefficients, joint
  accelerations), as a :class:`capjax.balance.active_set.BoundLayout`."""
  from capjax.balance.active_set import BoundLayout
  K = robot.contact_body.shape[0]
  nu, nl = nv - 6, 4 * K
  first = contact_rows(robot) + 6 + nu  # after the contact, base and torque rows
  rows = np.arange(first, first + nl + nu)
  cols = np.concatenate([np.arange(nv, nv + nl), np.arange(6, nv)])
  return BoundLayout(rows=rows, cols=cols)


def qp_problem_size(robot: Robot, nv: int, centroidal_rows: bool = False) -> Tuple[int, int]:
  """``(n, m)``: unknowns and constraint rows of the controller's QP."""
  K = robot.contact_body.shape[0]
  return nv + 4 * K, contact_rows(robot) + 6 + (nv - 6) + 4 * K + (nv - 6) + (5 if centroidal_rows else 0)
