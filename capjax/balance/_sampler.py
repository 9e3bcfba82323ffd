"""One process's sampler of candidate initial states of one scene (paper Sec. V-B).

:class:`_Sampler` loads a scene and draws one candidate at a time
(:meth:`_Sampler.candidate`): contact targets moved on their surfaces, a
random posture target and CoM ground target, the damped Gauss-Newton IK, the
joint-range, surface and collision checks, and a random velocity in the null
space of the contact Jacobian scaled within eq. (15) and the velocity limits.
It returns ``(code, state)``: a rejection code (the index in :data:`REASONS`,
0 when every geometric check passed) and a dict with ``qpos (nq,)``, ``qvel
(nv,)``, ``points``/``normals (K, 3)``, ``com``/``com_vel (3,)``,
``max_scale`` and ``scale`` (``None`` when rejected). The constants here set
the noise of every draw.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from capjax.balance._contact_model import (_contact_layout, _hull, _quat_mat, _rot_z, _sample_polygon, _skew,
                                           contact_model)
from capjax.mjx.bridge import root_body
from capjax.mjx.scenes import _rotvec, joint_velocity_limits, load_scene

#: Rejection codes of a candidate (index = code), as logged.
REASONS = ("accepted", "ik_not_converged", "joint_range", "self_collision", "env_collision",
           "off_surface", "not_static")
_OK, _IK, _RANGE, _SELF, _ENV, _SURFACE, _STATIC = range(len(REASONS))

#: Posture noise per joint group, relative to ``posture_noise`` (arms and head move more than
#: legs and chest, whose posture also moves the whole body).
GROUP_NOISE = {"leg": 1.0, "chest": 0.6, "head": 1.2, "arm": 1.5}

#: Spread of the random generalized velocity before its projection on the contacts' null space:
#: per joint group, times the joint velocity limit, and (linear [m/s], angular [rad/s]) for the
#: free base. The base and the legs move the CoM; the arms, head and wrists (fast limits, little
#: mass) would otherwise use up the velocity budget of the normalization. These values give a
#: median CoM speed of about 0.35 m/s on flat ground, roughly half the states capturable by the
#: point-mass test (sampling with ``sigma = vlim`` everywhere gives 0.1 m/s, 87% capturable).
VELOCITY_STD = {"leg": 1.0, "chest": 1.0, "head": 0.2, "arm": 0.3}
BASE_VELOCITY_STD = (3.0, 3.0)

#: Contact placement noise: feet shifted uniformly up to FOOT_SHIFT [m] along each axis of
#: their surface and yawed up to FOOT_YAW [rad] about its normal (redrawn until all 4 corners
#: are on the block's face), hands shifted uniformly in a disc of radius HAND_SHIFT [m] on the
#: wall; the CoM ground target is uniform in the feet's convex hull shrunk by COM_SHRINK about
#: its centroid.
FOOT_SHIFT, FOOT_YAW, HAND_SHIFT, COM_SHRINK = 0.03, 0.15, 0.1, 0.9

#: [rad] how far inside its range the IK keeps each joint.
IK_RANGE_MARGIN = 0.01

#: Robot-robot geom pairs whose bodies are at most this many joints apart in the kinematic tree
#: are not checked for self-collision: the links of one hip / shoulder / wrist overlap at
#: their common joint by construction, and pelvis-thigh or chest-upper-arm touch for
#: ordinary flexion (only primitive proxies model them).
SELF_COLLISION_SKIP = 3


class _Sampler:
  """Everything one process needs to draw candidates of one scene (models, indices, limits)."""

  def __init__(self, scene: str):
    self.scene = scene
    m = self.model = load_scene(scene)
    self.data = mujoco.MjData(m)
    self.cm = contact_model(m, scene)
    self.layout = _contact_layout(m)
    self.root = root_body(m)
    self.mass = float(m.body_subtreemass[self.root])
    hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    self.hinge_qpos = np.array([m.jnt_qposadr[j] for j in hinges])
    self.hinge_dofs = np.array([m.jnt_dofadr[j] for j in hinges])
    self.lo, self.hi = m.jnt_range[hinges, 0].copy(), m.jnt_range[hinges, 1].copy()
    self.vlim = joint_velocity_limits(m)
    # the IK keeps joints this far inside their ranges: at a bound eq. (15) forbids any velocity
    # towards it, and a direction that has some would get max_scale = 0
    self.ik_lo, self.ik_hi = self.lo + IK_RANGE_MARGIN, self.hi - IK_RANGE_MARGIN
    names = [m.joint(j).name for j in hinges]
    group = ["leg" if any(k in nm for k in ("hip", "knee", "ankle")) else
             "chest" if nm.startswith("chest") else "head" if nm.startswith("head") else "arm" for nm in names]
    # wide ranges get the full amplitude, narrow ones (hip roll, chest pitch) proportionally less
    self.noise = np.array([GROUP_NOISE[g] for g in group]) * np.clip((self.hi - self.lo) / 2, 0.3, 1.0)
    self.key = m.key_qpos[0].copy()
    mujoco.mj_resetDataKeyframe(m, self.data, 0)
    mujoco.mj_kinematics(m, self.data)
    # the targets are static world sites: their keyframe pose is their pose
    self.targets = [(self.data.site_xpos[t].copy(), self.data.site_xmat[t].reshape(3, 3).copy())
                    for _, t, _, _ in self.layout]
    self.faces = [self._face(t) for _, t, _, _ in self.layout]
    # sole corners in the sole site's frame: (+-0.1, +-0.07, 0), on its plane
    self.corners = []
    for s, _, kind, geoms in self.layout:
      if kind == "sole":
        Rs = _quat_mat(m.site_quat[s])
        self.corners.append(np.array([Rs.T @ (self.cm.local[self.cm.names.index(nm)] - m.site_pos[s])
                                      for nm, _ in geoms]))
      else:
        self.corners.append(None)
    # hand: unit vector from the sphere centre to its contact point, in the hand body frame
    self.hand_dir = []
    for s, _, kind, geoms in self.layout:
      if kind == "hand":
        k = self.cm.names.index(geoms[0][0])
        r = float(m.geom_size[geoms[0][1], 0])
        self.hand_dir.append((self.cm.local[k] - m.site_pos[s]) / r)
      else:
        self.hand_dir.append(None)
    self.hand_radius = {s: float(m.geom_size[g[0][1], 0]) for s, _, kind, g in self.layout if kind == "hand"}
    self._init_collision()
    self.sigma = np.concatenate([[BASE_VELOCITY_STD[0]] * 3, [BASE_VELOCITY_STD[1]] * 3,
                                 self.vlim * np.array([VELOCITY_STD[g] for g in group])])

  # ---- surfaces and collisions

  def _face(self, t: int):
    """The env box face target site ``t`` lies on: ``(centre (3,), R (3, 3), tangential half
    sizes (2,), tangential axes [a, b])``; None for a plane (no edge) or no box."""
    m, d = self.model, self.data
    b = m.site_bodyid[t]
    for g in range(m.ngeom):
      if m.geom_bodyid[g] == b and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
        # static geoms: their pose at the keyframe is their pose
        R = d.geom_xmat[g].reshape(3, 3).copy()
        axis = int(np.argmax(np.abs(R.T @ d.site_xmat[t].reshape(3, 3)[:, 2])))
        other = [a for a in range(3) if a != axis]
        return d.geom_xpos[g].copy(), R, m.geom_size[g, other].copy(), other
    return None

  @staticmethod
  def _on_face(face, points: np.ndarray) -> bool:
    """Do world ``points (k, 3)`` lie within ``face`` (tangentially; None: a plane)?"""
    if face is None:
      return True
    c, R, half, other = face
    loc = (points - c) @ R
    return bool(np.all(np.abs(loc[:, other]) <= half))

  def _init_collision(self):
    """A copy of the model whose robot geoms collide with each other (bit 2) and, except the
    designed contact geoms and sole boxes, with the environment (env geoms have contype 1)."""
    m = self.cmodel = load_scene(self.scene)
    self.cdata = mujoco.MjData(m)
    robot = m.body_rootid[m.geom_bodyid] == self.root
    designed = set(g for _, _, _, gs in self.layout for _, g in gs)
    designed |= {m.geom(nm).id for nm in ("r_sole", "l_sole")}
    for g in np.flatnonzero(robot):
      m.geom_contype[g] = 2
      m.geom_conaffinity[g] = 2 if g in designed else 3
      m.geom_margin[g] = 0.0
    # the broad phase filters body pairs by the OR of their geoms' bits first
    m.body_contype[:] = 0
    m.body_conaffinity[:] = 0
    for g in range(m.ngeom):
      m.body_contype[m.geom_bodyid[g]] |= m.geom_contype[g]
      m.body_conaffinity[m.geom_bodyid[g]] |= m.geom_conaffinity[g]
    self.robot_geom = robot
    # kinematic-tree distance between bodies, to skip pairs that overlap at a joint
    nb = m.nbody
    depth = np.zeros(nb, int)
    for b in range(1, nb):
      depth[b] = depth[m.body_parentid[b]] + 1
    anc = [[b] for b in range(nb)]
    for b in range(nb):
      while anc[b][-1] != 0:
        anc[b].append(int(m.body_parentid[anc[b][-1]]))
    self.tree_dist = np.zeros((nb, nb), int)
    for a in range(nb):
      sa = set(anc[a])
      for b in range(nb):
        lca = next(x for x in anc[b] if x in sa)
        self.tree_dist[a, b] = depth[a] + depth[b] - 2 * depth[lca]

  def _collision(self, q: np.ndarray) -> int:
    """``_SELF`` / ``_ENV`` if some robot link penetrates another (not adjacent) or the environment."""
    m, d = self.cmodel, self.cdata
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_collision(m, d)
    env = False
    for i in range(d.ncon):
      c = d.contact[i]
      if c.dist >= 0.0:
        continue
      g1, g2 = c.geom
      b1, b2 = m.geom_bodyid[g1], m.geom_bodyid[g2]
      if self.robot_geom[g1] and self.robot_geom[g2]:
        if self.tree_dist[b1, b2] > SELF_COLLISION_SKIP:
          return _SELF
      else:
        env = True
    return _ENV if env else _OK

  # ---- inverse kinematics

  def _tasks(self, q, targets, com_xy):
    """Hard-task residual ``r1`` and Jacobian ``J1`` at ``q`` (updates ``self.data``)."""
    m, d = self.model, self.data
    nv = m.nv
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    rows, jacs = [], []
    for (s, _, kind, _), (tp, tR), hd in zip(self.layout, targets, self.hand_dir):
      jp, jr = np.zeros((3, nv)), np.zeros((3, nv))
      mujoco.mj_jacSite(m, d, jp, jr, s)
      rows.append(d.site_xpos[s] - tp)
      jacs.append(jp)
      if kind == "sole":
        # world rotation error R_s R_t^T: its derivative is the angular Jacobian
        rows.append(_rotvec(d.site_xmat[s].reshape(3, 3) @ tR.T))
        jacs.append(jr)
      else:
        # the body-fixed contact direction must point into the wall (-normal): its two
        # tangential components vanish; d(R h)/dq = omega x (R h)
        h = d.xmat[m.site_bodyid[s]].reshape(3, 3) @ hd
        T = tR[:, :2]
        rows.append(T.T @ h)
        jacs.append(T.T @ _skew(-h) @ jr)
    jc = np.zeros((3, nv))
    mujoco.mj_jacSubtreeCom(m, d, jc, self.root)
    rows.append(d.subtree_com[self.root][:2] - com_xy)
    jacs.append(jc[:2])
    return np.concatenate(rows), np.concatenate(jacs)

  def _soft(self, q, q_post, w_upright=1.0):
    """Soft tasks: joints towards ``q_post`` and the pelvis upright (uses ``self.data``)."""
    m, d = self.model, self.data
    nv = m.nv
    jp, jr = np.zeros((3, nv)), np.zeros((3, nv))
    mujoco.mj_jacBody(m, d, jp, jr, self.root)
    z = d.xmat[self.root].reshape(3, 3)[:, 2]
    dz = _skew(-z) @ jr
    jpost = np.zeros((len(self.hinge_dofs), nv))
    jpost[np.arange(len(self.hinge_dofs)), self.hinge_dofs] = 1.0
    r = np.concatenate([q[self.hinge_qpos] - q_post, w_upright * z[:2]])
    return r, np.concatenate([jpost, w_upright * dz[:2]])

  def _step(self, qh, r1, J1, r2=None, J2=None, damping=1e-4, soft_step=0.1):
    """One Gauss-Newton step ``dq (nv,)`` from hinge angles ``qh``: the hard tasks ``(r1, J1)``
    exactly (least squares if they cannot be), the soft ``(r2, J2)`` in their null space.

    A joint that the step would carry past its range (narrowed by :data:`IK_RANGE_MARGIN`) is
    moved onto that bound and taken out of the solve (a small active set), so every iterate
    stays in range: clipping instead would break the contacts, and the scene keyframes have
    joints at their bounds (chest pitch).
    """
    nv = self.model.nv
    fixed = np.zeros(nv)  # the step of the joints taken out (to their bound)
    free = np.ones(nv, bool)
    for _ in range(6):
      A1 = J1[:, free]
      b1 = r1 + J1 @ fixed
      U, S, Vt = np.linalg.svd(A1, full_matrices=True)
      rank = int(np.sum(S > 1e-8 * S[0]))
      x = -Vt[:rank].T @ ((U[:, :rank].T @ b1) / S[:rank])
      if J2 is not None:
        Z = Vt[rank:].T
        A = J2[:, free] @ Z
        b2 = r2 + J2 @ fixed + J2[:, free] @ x
        null = -Z @ np.linalg.solve(A.T @ A + damping * np.eye(A.shape[1]), A.T @ b2)
        # short secondary steps: the null space turns as q moves, and long posture steps
        # near a singular arm make the iteration cycle instead of converging
        x = x + null * min(1.0, soft_step / max(np.abs(null).max(), 1e-300))
      dq = fixed.copy()
      dq[free] = x
      qn = qh + dq[self.hinge_dofs]
      out = (qn < self.ik_lo) | (qn > self.ik_hi)
      if not out.any():
        break
      dofs = self.hinge_dofs[out]
      free[dofs] = False
      fixed[dofs] = np.clip(qn[out], self.ik_lo[out], self.ik_hi[out]) - qh[out]
    else:
      dq[self.hinge_dofs] = np.clip(qn, self.ik_lo, self.ik_hi) - qh  # rare: give up exactness this step
    return dq

  def ik(self, q, targets, com_xy, q_post, iterations=60):
    """Damped Gauss-Newton IK: ``(q (nq,), hard-task error (max abs))``.

    Hard tasks (contacts on ``targets``, CoM ground projection on ``com_xy``) are solved
    exactly at each step; the posture (towards ``q_post``) and the upright pelvis act in
    their null space; joints stay in range (:meth:`_step`). Unlike
    :func:`capjax.mjx.scenes.solve_keyframe` the steps are long (the start is close).
    """
    m = self.model
    q = q.copy()
    errs = []
    for it in range(iterations):
      r1, J1 = self._tasks(q, targets, com_xy)
      errs.append(np.abs(r1).max())
      if it >= 10 and errs[-1] > 0.5 * errs[-6]:
        # stalled: the posture and the range bounds (the active set of _step) can make
        # the iteration cycle; the pure Newton steps below finish the contacts
        break
      r2, J2 = self._soft(q, q_post)
      dq = self._step(q[self.hinge_qpos], r1, J1, r2, J2)
      big = np.abs(dq).max()
      if big > 0.3:  # long steps leave the linearization's basin
        dq *= 0.3 / big  # (q and q + dq in range: so is every point between)
      mujoco.mj_integratePos(m, q, dq, 1.0)
      mujoco.mju_normalize4(q[3:7])
      if errs[-1] < 1e-10 and big < 1e-5:
        break
    # polish the hard tasks to round-off with pure Newton steps
    for _ in range(8):
      r1, J1 = self._tasks(q, targets, com_xy)
      if np.abs(r1).max() < 1e-13:
        break
      dq = self._step(q[self.hinge_qpos], r1, J1)
      mujoco.mj_integratePos(m, q, dq, 1.0)
      mujoco.mju_normalize4(q[3:7])
    r1, _ = self._tasks(q, targets, com_xy)
    return q, float(np.abs(r1).max())

  # ---- one candidate

  def perturbed_targets(self, rng, foot_shift, foot_yaw, hand_shift, tries=100):
    """Targets ``[(pos (3,), R (3, 3))]`` moved on their surfaces, or None if no move keeps
    every contact on its face in ``tries`` draws."""
    out = []
    for (s, _, kind, _), (tp, tR), face, corners in zip(self.layout, self.targets, self.faces, self.corners):
      for _ in range(tries):
        if kind == "sole":
          R = tR @ _rot_z(rng.uniform(-foot_yaw, foot_yaw))
          p = tp + tR[:, :2] @ rng.uniform(-foot_shift, foot_shift, 2)
          pts = p + corners @ R.T
        else:
          R = tR
          rho, phi = hand_shift * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
          p = tp + tR[:, :2] @ (rho * np.array([math.cos(phi), math.sin(phi)]))
          pts = (p - self.hand_radius[s] * tR[:, 2])[None]
        if self._on_face(face, pts):
          break
      else:
        return None
      out.append((p, R))
    return out

  def candidate(self, rng, ddq_max, posture_noise, foot_shift=FOOT_SHIFT, foot_yaw=FOOT_YAW,
                hand_shift=HAND_SHIFT, com_shrink=COM_SHRINK):
    """One candidate: ``(code, state dict or None)`` (code 0: passed the geometric checks)."""
    m, d = self.model, self.data
    # (reproducibility only needs each chunk to run the same draws from its own stream)
    targets = self.perturbed_targets(rng, foot_shift, foot_yaw, hand_shift)
    q_post = self.key[self.hinge_qpos] + posture_noise * self.noise * rng.uniform(-1.0, 1.0, len(self.noise))
    q_post = np.clip(q_post, self.lo + 0.05, self.hi - 0.05)
    u = rng.random()
    v0 = rng.standard_normal(m.nv) * self.sigma
    if targets is None:
      return _SURFACE, None
    feet = np.concatenate([p + c @ R.T for (p, R), c in zip(targets, self.corners) if c is not None])
    com_xy = _sample_polygon(rng, _hull(feet[:, :2]), com_shrink)
    q, err = self.ik(self.key, targets, com_xy, q_post)
    if not np.isfinite(err) or err > 1e-6:
      return _IK, None
    qh = q[self.hinge_qpos]
    if np.any(qh < self.lo) or np.any(qh > self.hi):
      return _RANGE, None
    # the hand must touch with the side it touched with at the keyframe (not flipped through)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    for (s, _, kind, _), (_, tR), hd in zip(self.layout, targets, self.hand_dir):
      if kind == "hand" and (d.xmat[m.site_bodyid[s]].reshape(3, 3) @ hd) @ tR[:, 2] > -0.5:
        return _IK, None
    code = self._collision(q)
    if code != _OK:
      return code, None
    return _OK, self._velocity(q, v0, u, ddq_max)

  def _velocity(self, q, v0, u, ddq_max):
    """The state dict of configuration ``q`` with a random velocity (see the module doc)."""
    m, d, cm = self.model, self.data, self.cm
    nv = m.nv
    d.qpos[:] = q
    d.qvel[:] = 0.0
    mujoco.mj_fwdPosition(m, d)
    R = d.xmat[cm.body].reshape(-1, 3, 3)
    points = d.xpos[cm.body] + np.einsum("kij,kj->ki", R, cm.local)
    J = np.zeros((3 * len(cm.body), nv))
    for k, (b, p) in enumerate(zip(cm.body, points)):
      mujoco.mj_jac(m, d, J[3 * k:3 * k + 3], None, p, int(b))
    _, S, Vt = np.linalg.svd(J, full_matrices=True)
    rank = int(np.sum(S > 1e-9 * S[0]))
    Z = Vt[rank:].T  # orthonormal null-space basis: J Z = 0 to round-off
    # projection of v0 onto the null space in the metric diag(1 / sigma^2): each dof keeps
    # about the spread sigma asks for, rather than the arms' big limits dominating
    W = 1.0 / self.sigma ** 2
    v = Z @ np.linalg.solve(Z.T @ (W[:, None] * Z), Z.T @ (W * v0))
    vh = v[self.hinge_dofs]
    v = v / np.max(np.abs(vh) / self.vlim)
    vh = v[self.hinge_dofs]
    qh = q[self.hinge_qpos]
    up = np.minimum(np.sqrt(2 * ddq_max * np.maximum(self.hi - qh, 0.0)), self.vlim)
    down = np.minimum(np.sqrt(2 * ddq_max * np.maximum(qh - self.lo, 0.0)), self.vlim)
    with np.errstate(divide="ignore"):
      lim = np.where(vh > 0, up / vh, np.where(vh < 0, down / -vh, np.inf))
    max_scale = float(np.min(lim))
    scale = u * max_scale
    qvel = scale * v
    Mv = np.zeros(nv)
    mujoco.mj_mulM(m, d, Mv, qvel)
    # the free joint's translational rows of M qvel are the linear momentum (world frame)
    return dict(qpos=q, qvel=qvel, points=points, normals=cm.normal.copy(), com=d.subtree_com[self.root].copy(),
                com_vel=Mv[:3] / self.mass, max_scale=max_scale, scale=scale)
