"""Random initial states of the built-in humanoid for the push-recovery test (paper Sec. V-B).

The paper starts each simulation from a random configuration ``q`` in contact
and a random velocity ``v`` (as if an impulse had just hit the robot):

* ``q``: every contact in touch on its surface (soles flat), the CoM above the
  support polygon (here: in static equilibrium, the multi-contact
  generalization), no self-collision, joints in their ranges;
* ``v``: zero velocity at every contact point, and every joint able to stop
  before its position bound with the deceleration ``ddq_max`` (eq. 15), within
  its velocity limit.

This module draws such states offline with numpy and MuJoCo's C API (no JAX
except for the final static-equilibrium LP, batched in the calling process):

1. perturb the scene's keyframe 0: joint posture (uniform noise), the contact
   targets on their surfaces (feet shifted and yawed, hands shifted on the wall)
   and a CoM ground-projection target inside the feet's support area;
2. a damped Gauss-Newton IK puts every contact exactly on its target (contacts
   and CoM hard, the posture and an upright pelvis in their null space);
3. reject: IK not converged, joints out of range, a contact off its surface's
   face, self-collision (or the robot's links in the environment), and CoM not
   in static equilibrium (:func:`capjax.static_equilibrium_robustness` <= 0);
4. a random direction in the null space of the stacked contact-point Jacobian,
   scaled by ``u * max_scale`` (``u ~ U(0, 1)``, ``max_scale`` the largest factor
   that satisfies eq. 15 and the velocity limits).

Self-collision: the robot's geoms never collide in the scenes (contype 0), so a copy of
the model gives every robot geom a collision bit of its own and runs MuJoCo's collision
detection on the primitive link geoms (capsules, boxes, spheres): a penetration between
two links more than :data:`SELF_COLLISION_SKIP` joints apart is a self-collision, and one
between a link other than the soles and touching hands and the environment (a knee in
the wall, the free hand in the floor) is rejected too.

Candidates are drawn in fixed-size chunks, each with its own seed
(``SeedSequence([seed, scene index, chunk index])``), over a process pool; the
first ``n`` accepted in chunk order are kept, so the result does not depend on
the number of workers. Command line::

  python -m capjax.balance.sampling --scene flat --n 10000 --seed 0 --out out/initial_flat.npz
  python -m capjax.balance.sampling --scene all --n 10000 --out out/initial_{scene}.npz
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import time
from pathlib import Path
from typing import Dict, List, NamedTuple, Optional, Tuple

import mujoco
import numpy as np

from capjax.mjx.bridge import root_body
from capjax.mjx.scenes import SCENES, _rotvec, joint_velocity_limits, load_scene

log = logging.getLogger(__name__)

#: Friction coefficient of every contact (the scenes' geoms all carry 0.5, the paper's value).
MU = 0.5

#: Candidates per chunk (one seed each chunk; fixed so results do not depend on ``workers``).
CHUNK = 16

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


class ContactModel(NamedTuple):
  """The robot's contact points (fixed in their bodies) of a scene.

  Feet first (right foot's 4 sole corners, left foot's 4), then the right hand, then the
  left hand, as the scene has them: ``K`` = 8 (flat, tilted), 9 (wall_hand), 10 (two_hands).

  Attributes:
    body: ``(K,)`` int, the MuJoCo body id of each point.
    local: ``(K, 3)`` [m] the point in its body's frame. Sole corners: the lowest points of
      the corner spheres, ``(+-0.1, +-0.07, -0.105)``, on the sole plane. Hands: the hand
      sphere's centre minus its radius times the wall normal, at the scene's keyframe 0.
    normal: ``(K, 3)`` world surface normal at each point (z axis of the matching
      ``target_*`` site, out of the surface into the robot).
    mu: friction coefficient (0.5).
    names: ``K`` names: the corner geoms' (``r_sole_fl``, ...) and ``r_hand`` / ``l_hand``.
  """

  body: np.ndarray
  local: np.ndarray
  normal: np.ndarray
  mu: float
  names: Tuple[str, ...]


class InitialStates(NamedTuple):
  """``n`` random initial states of one scene (paper Sec. V-B).

  Attributes:
    qpos: ``(n, nq)`` configurations (free base position [m] and quaternion, then joints [rad]).
    qvel: ``(n, nv)`` velocities (MuJoCo's: base linear in world frame [m/s], base angular in
      the base frame [rad/s], joints [rad/s]); zero at every contact point.
    points: ``(n, K, 3)`` [m] world contact points (:class:`ContactModel` order).
    normals: ``(n, K, 3)`` world contact normals (unit).
    com: ``(n, 3)`` [m] the robot's centre of mass.
    com_vel: ``(n, 3)`` [m/s] its velocity.
    max_scale: ``(n,)`` the largest factor on the sampled direction that eq. (15) and the
      velocity limits allow (directions are normalized so that ``max_j |d_j| / vlim_j = 1``,
      hence ``max_scale <= 1``).
    scale: ``(n,)`` the factor used, ``u * max_scale`` with ``u ~ U(0, 1)``: ``qvel = scale * d``.
    seed: the seed.
    scene: the scene name.
    robustness: ``(n,)`` [N] static-equilibrium robustness of the configuration (> 0).
    attempts: candidates drawn (in chunk order) up to the ``n``-th accepted one.
  """

  qpos: np.ndarray
  qvel: np.ndarray
  points: np.ndarray
  normals: np.ndarray
  com: np.ndarray
  com_vel: np.ndarray
  max_scale: np.ndarray
  scale: np.ndarray
  seed: int
  scene: str
  robustness: Optional[np.ndarray] = None
  attempts: int = 0

  @property
  def acceptance(self) -> float:
    """Accepted / drawn candidates."""
    return len(self.qpos) / self.attempts if self.attempts else float("nan")


# --------------------------------------------------------------------------------------
# The contact model.


def _contact_layout(model: mujoco.MjModel):
  """``[(robot site, target site, kind, [(name, geom id or -1)])]``, feet then hands, right first."""
  out = []
  for side in ("r", "l"):
    foot = model.site(f"{side}_sole").bodyid[0]
    corners = [(model.geom(g).name, g) for g in range(model.ngeom)
               if model.geom(g).name.startswith(f"{side}_sole_") and model.geom_bodyid[g] == foot]
    out.append((model.site(f"{side}_sole").id, model.site(f"target_{side}_sole").id, "sole", corners))
  for side in ("r", "l"):
    try:
      t = model.site(f"target_{side}_hand").id
    except KeyError:
      continue
    out.append((model.site(f"{side}_hand").id, t, "hand", [(f"{side}_hand", model.geom(f"{side}_hand").id)]))
  return out


def contact_model(model: mujoco.MjModel, scene: str) -> ContactModel:
  """The :class:`ContactModel` of scene ``scene`` (one of :data:`SCENES`) for ``model``.

  ``model`` is the scene's model (:func:`capjax.mjx.scenes.load_scene`); its keyframe 0
  fixes the hands' contact points in their bodies.
  """
  if scene not in SCENES:
    raise ValueError(f"unknown scene {scene!r}; choose one of {SCENES}")
  data = mujoco.MjData(model)
  mujoco.mj_resetDataKeyframe(model, data, 0)
  mujoco.mj_kinematics(model, data)
  body, local, normal, names = [], [], [], []
  for s, t, kind, geoms in _contact_layout(model):
    n = data.site_xmat[t].reshape(3, 3)[:, 2].copy()
    b = int(model.site_bodyid[s])
    for name, g in geoms:
      r = float(model.geom_size[g, 0])
      if kind == "sole":
        # lowest point of the corner sphere along the sole's normal (the site's z axis)
        z = _quat_mat(model.site_quat[s])[:, 2]
        p = model.geom_pos[g] - r * z
      else:
        c = data.site_xpos[s]
        R = data.xmat[b].reshape(3, 3)
        p = R.T @ (c - r * n - data.xpos[b])
      body.append(b)
      local.append(p)
      normal.append(n)
      names.append(name)
  return ContactModel(body=np.array(body, int), local=np.array(local), normal=np.array(normal), mu=MU,
                      names=tuple(names))


def _quat_mat(quat: np.ndarray) -> np.ndarray:
  R = np.zeros(9)
  mujoco.mju_quat2Mat(R, np.asarray(quat, float))
  return R.reshape(3, 3)


def _rot_z(a: float) -> np.ndarray:
  c, s = math.cos(a), math.sin(a)
  return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _skew(v: np.ndarray) -> np.ndarray:
  """``[v]x (3, 3)``: ``_skew(v) @ w == cross(v, w)``."""
  return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _hull(p: np.ndarray) -> np.ndarray:
  """Counter-clockwise convex hull ``(m, 2)`` of points ``(k, 2)`` (monotone chain)."""
  p = p[np.lexsort((p[:, 1], p[:, 0]))]
  cross = lambda o, a, b: (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
  lower, upper = [], []
  for x in p:
    while len(lower) >= 2 and cross(lower[-2], lower[-1], x) <= 0:
      lower.pop()
    lower.append(x)
  for x in p[::-1]:
    while len(upper) >= 2 and cross(upper[-2], upper[-1], x) <= 0:
      upper.pop()
    upper.append(x)
  return np.array(lower[:-1] + upper[:-1])


def _sample_polygon(rng: np.random.Generator, poly: np.ndarray, shrink: float) -> np.ndarray:
  """A uniform point ``(2,)`` in convex polygon ``poly (m, 2)`` shrunk by ``shrink`` about its centroid."""
  a, b, c = poly[0], poly[1:-1], poly[2:]
  area = 0.5 * ((b[:, 0] - a[0]) * (c[:, 1] - a[1]) - (b[:, 1] - a[1]) * (c[:, 0] - a[0]))
  centroid = (area[:, None] * (a + b + c) / 3).sum(0) / area.sum()
  i = rng.choice(len(area), p=area / area.sum())
  u, v = rng.random(2)
  if u + v > 1:
    u, v = 1 - u, 1 - v
  p = a + u * (b[i] - a) + v * (c[i] - a)
  return centroid + shrink * (p - centroid)


# --------------------------------------------------------------------------------------
# The per-process sampler.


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


_SAMPLERS: Dict[str, _Sampler] = {}


def _sampler(scene: str) -> _Sampler:
  if scene not in _SAMPLERS:
    _SAMPLERS[scene] = _Sampler(scene)
  return _SAMPLERS[scene]


def _chunk(args):
  """Worker: ``(codes (CHUNK,), [state dicts of code 0])`` of chunk ``index``."""
  scene, seed, index, ddq_max, posture_noise = args
  s = _sampler(scene)
  rng = np.random.default_rng(np.random.SeedSequence([seed, SCENES.index(scene), index]))
  codes, states = [], []
  for _ in range(CHUNK):
    code, st = s.candidate(rng, ddq_max, posture_noise)
    codes.append(code)
    if st is not None:
      states.append(st)
  return np.array(codes), states


def _robustness(com, points, normals, mass) -> np.ndarray:
  """Static-equilibrium robustness [N] of ``(m,)`` states, in float64, padded to few shapes."""
  import jax
  import capjax
  m = len(com)
  size = max(64, 1 << (m - 1).bit_length())  # powers of two: few jit compilations
  pad = lambda x: np.concatenate([x, np.repeat(x[:1], size - m, 0)])
  with jax.enable_x64(True):
    contacts = capjax.make_contacts(pad(points), pad(normals), MU)
    return np.asarray(capjax.static_equilibrium_robustness(pad(com), contacts, mass))[:m]


def sample_initial_states(scene: str, n: int, seed: int = 0, *, ddq_max: float = 10.0,
                          posture_noise: float = 0.3, workers: Optional[int] = None) -> InitialStates:
  """``n`` random initial states of scene ``scene`` (paper Sec. V-B; see the module doc).

  Args:
    scene: one of :data:`capjax.mjx.scenes.SCENES`.
    n: states to return.
    seed: the seed; the result depends only on ``(scene, n, seed, ddq_max, posture_noise)``.
    ddq_max: [rad/s^2] the joint deceleration of eq. (15).
    posture_noise: [rad] half-width of the uniform joint noise, times :data:`GROUP_NOISE` and
      ``clip(range / 2, 0.3, 1)`` per joint.
    workers: processes (default ``os.cpu_count()``); 1 runs in this process.

  Returns:
    :class:`InitialStates`; the acceptance rate and the rejection reasons are logged
    (``logging`` INFO), ``.acceptance`` has the rate.
  """
  if scene not in SCENES:
    raise ValueError(f"unknown scene {scene!r}; choose one of {SCENES}")
  if n < 1:
    raise ValueError(f"n must be positive, got {n}")
  workers = max(1, int(workers or os.cpu_count() or 1))
  t0 = time.perf_counter()
  mass = _sampler(scene).mass
  codes: List[np.ndarray] = []
  states: List[dict] = []  # candidates that passed every check, in chunk order
  accepted, next_chunk, pool = 0, 0, None
  try:
    while accepted < n:
      drawn = next_chunk * CHUNK
      rate = max(accepted / drawn, 0.05) if drawn else 0.5
      count = max(workers, math.ceil(1.1 * (n - accepted) / rate / CHUNK))
      if not drawn:
        count = min(count, 4 * workers)  # a pilot round measures the acceptance rate
      if drawn > 200 * n + 50 * CHUNK:
        raise RuntimeError(f"{scene}: only {accepted} of {drawn} candidates accepted")
      tasks = [(scene, int(seed), i, float(ddq_max), float(posture_noise))
               for i in range(next_chunk, next_chunk + count)]
      next_chunk += count
      if workers == 1 or count == 1:
        results = [_chunk(t) for t in tasks]
      else:
        if pool is None:
          pool = _pool(workers)
        results = pool.map(_chunk, tasks, chunksize=1)
      new = [st for _, sts in results for st in sts]
      if new:
        rob = _robustness(np.array([s["com"] for s in new]), np.array([s["points"] for s in new]),
                          np.array([s["normals"] for s in new]), mass)
      k = 0
      for c, _ in results:
        c = c.copy()
        for i in np.flatnonzero(c == _OK):
          new[k]["robustness"] = float(rob[k])
          if rob[k] > 0:
            states.append(new[k])
          else:
            c[i] = _STATIC
          k += 1
        codes.append(c)
      accepted = len(states)
  finally:
    if pool is not None:
      pool.close()
      pool.join()
  codes = np.concatenate(codes)
  attempts = int(np.flatnonzero(codes == _OK)[n - 1]) + 1  # up to the n-th accepted: worker-independent
  hist = np.bincount(codes[:attempts], minlength=len(REASONS))
  log.info("%s: %d of %d candidates accepted (%.1f%%) in %.1f s; rejected: %s", scene, n, attempts,
           100 * n / attempts, time.perf_counter() - t0,
           ", ".join(f"{REASONS[i]} {hist[i]}" for i in range(1, len(REASONS)) if hist[i]))
  states = states[:n]
  stack = lambda key: np.array([s[key] for s in states])
  return InitialStates(qpos=stack("qpos"), qvel=stack("qvel"), points=stack("points"), normals=stack("normals"),
                       com=stack("com"), com_vel=stack("com_vel"), max_scale=stack("max_scale"), scale=stack("scale"),
                       seed=int(seed), scene=scene, robustness=stack("robustness"), attempts=attempts)


def _pool(workers: int):
  # spawn, not fork: the caller may have started JAX's threads, which fork can deadlock; one
  # BLAS thread per worker (the matrices are tiny and the workers already fill the cores)
  saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
  os.environ.update({k: "1" for k in saved})
  try:
    return multiprocessing.get_context("spawn").Pool(workers)
  finally:
    for k, v in saved.items():
      if v is None:
        os.environ.pop(k, None)
      else:
        os.environ[k] = v


# --------------------------------------------------------------------------------------
# Files and command line.


def take_states(states: InitialStates, index) -> InitialStates:
  """The states ``index`` (a slice or integer indices) of ``states``; scalar fields are kept."""
  return type(states)(**{k: (v[index] if isinstance(v, np.ndarray) and v.ndim else v)
                         for k, v in states._asdict().items()})


def save_initial_states(path, states: InitialStates) -> None:
  """Writes ``states`` to ``path`` (``.npz``; folders are created)."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  fields = {k: v for k, v in states._asdict().items() if v is not None}
  fields["scene"] = np.array(states.scene)
  np.savez_compressed(path, **fields)  # float arrays of random states: about 0.7 of the plain size


def load_initial_states(path) -> InitialStates:
  """Reads what :func:`save_initial_states` wrote."""
  with np.load(path) as f:
    data = {k: f[k] for k in f.files}
  data["seed"] = int(data["seed"])
  data["scene"] = str(data["scene"])
  data["attempts"] = int(data.get("attempts", 0))
  return InitialStates(**data)


def _main(argv=None) -> None:
  """Samples initial states of the push-recovery test (paper Sec. V-B) and saves them."""
  import argparse
  parser = argparse.ArgumentParser(prog="python -m capjax.balance.sampling", description=_main.__doc__)
  parser.add_argument("--scene", default="flat", choices=SCENES + ("all",))
  parser.add_argument("--n", type=int, default=10000)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--ddq-max", type=float, default=10.0)
  parser.add_argument("--posture-noise", type=float, default=0.3)
  parser.add_argument("--workers", type=int, default=None)
  parser.add_argument("--out", default="out/initial_{scene}.npz",
                      help="output file; '{scene}' is replaced by the scene name")
  args = parser.parse_args(argv)
  logging.basicConfig(level=logging.INFO, format="%(message)s")
  # through the package module (not __main__), so that the spawned workers import it by name
  from capjax.balance import sampling
  for scene in SCENES if args.scene == "all" else (args.scene,):
    out = args.out.format(scene=scene)
    if args.scene == "all" and "{scene}" not in args.out:
      p = Path(out)
      out = str(p.with_name(f"{p.stem}_{scene}{p.suffix}"))
    st = sampling.sample_initial_states(scene, args.n, args.seed, ddq_max=args.ddq_max,
                                        posture_noise=args.posture_noise, workers=args.workers)
    sampling.save_initial_states(out, st)
    speed = np.linalg.norm(st.com_vel, axis=1)
    print(f"{scene}: {len(st.qpos)} states -> {out}; acceptance {100 * st.acceptance:.1f}%; "
          f"CoM speed [m/s] median {np.median(speed):.3f}, 90% {np.quantile(speed, 0.9):.3f}, "
          f"max {speed.max():.3f}")


if __name__ == "__main__":
  _main()
