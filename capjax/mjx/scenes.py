"""The built-in humanoid's scenes: loading them, and how their standing keyframes were made.

The four scenes follow the paper's four settings (Sec. V, Fig. 4):

* ``flat``: both feet on flat ground (2 coplanar contacts);
* ``tilted``: each foot on its own, differently tilted block (2 non-coplanar);
* ``wall_hand``: feet plus the right hand on a side wall (3);
* ``two_hands``: feet plus both hands on a wall in front (4).

Each is an MJCF file ``capjax/assets/scene_<name>.xml`` that includes
``humanoid.xml``; keyframe 0 is the standing start (at rest, soles flat and
hands touching). The keyframes were computed offline by :func:`solve_keyframe`
(a small damped Gauss-Newton IK on MuJoCo's C API) and hard-coded in the XML;
``python -m capjax.mjx.scenes`` prints them again.

Every scene marks its contact targets with world sites ``target_<site>`` (e.g.
``target_r_sole``, ``target_r_hand``) whose z axis is the surface normal; the IK
puts the robot's site ``<site>`` there.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Dict, Optional

import mujoco
import numpy as np

#: The scene names, in the order of the paper's Fig. 4 (2 coplanar, 2 non-coplanar, 3, 4 contacts).
SCENES = ("flat", "tilted", "wall_hand", "two_hands")

#: Where the MJCF files live (shipped as package data).
ASSETS = Path(__file__).resolve().parents[1] / "assets"

#: Robot-environment contact points each scene's keyframe 0 has: 4 sole corners per foot, 1 per hand.
EXPECTED_CONTACTS = {"flat": 8, "tilted": 8, "wall_hand": 9, "two_hands": 10}

#: Joint velocity limits [rad/s], one per hinge joint / actuator in qpos order (HRP-2-like,
#: 2.2 to 9.1 rad/s). The same numbers are the custom numeric ``joint_velocity_limit`` of
#: ``humanoid.xml`` (MuJoCo has no velocity-limit attribute), read by :func:`joint_velocity_limits`.
JOINT_VELOCITY_LIMITS = np.array(
    [4.0, 3.6, 4.4, 4.4, 4.8, 3.6,  # right leg: hip yaw, roll, pitch, knee, ankle pitch, roll
     4.0, 3.6, 4.4, 4.4, 4.8, 3.6,  # left leg
     3.1, 2.2,  # chest yaw, pitch
     6.0, 6.0,  # head yaw, pitch
     4.0, 4.0, 5.6, 5.6, 8.0, 9.1, 9.1,  # right arm: shoulder pitch, roll, yaw, elbow, wrist yaw, pitch, roll
     4.0, 4.0, 5.6, 5.6, 8.0, 9.1, 9.1])  # left arm

#: The half-sitting posture the IK starts from and is pulled towards [rad], by joint name
#: (joints not listed: 0).
NOMINAL_POSTURE = {
    "r_hip_pitch": -0.25, "r_knee": 0.5, "r_ankle_pitch": -0.25,
    "l_hip_pitch": -0.25, "l_knee": 0.5, "l_ankle_pitch": -0.25,
    "r_shoulder_pitch": 0.1, "r_shoulder_roll": -0.15, "r_elbow": -0.4,
    "l_shoulder_pitch": 0.1, "l_shoulder_roll": 0.15, "l_elbow": -0.4,
}

#: Per-scene changes to :data:`NOMINAL_POSTURE`: an arm that reaches a wall starts the IK
#: raised towards it (from hanging arms Gauss-Newton can stall in a local minimum).
SCENE_POSTURE = {
    "wall_hand": {"r_shoulder_roll": -1.0, "r_elbow": -0.6},
    "two_hands": {"r_shoulder_pitch": -1.0, "r_elbow": -0.5, "l_shoulder_pitch": -1.0, "l_elbow": -0.5},
}

#: Penetration [m] the keyframes give every contact, so that MuJoCo sees each one as
#: active (dist < 0) from the first step; about its steady sinking under its weight (0.1-0.15 mm).
KEYFRAME_DEPTH = 1e-4


def scene_path(name: str) -> Path:
  """The MJCF file of scene ``name`` (one of :data:`SCENES`)."""
  if name not in SCENES:
    raise ValueError(f"unknown scene {name!r}; choose one of {SCENES}")
  return ASSETS / f"scene_{name}.xml"


def load_scene(name: str) -> mujoco.MjModel:
  """Loads scene ``name`` (one of :data:`SCENES`); keyframe 0 is the standing start.

  Use ``mujoco.mj_resetDataKeyframe(model, data, 0)`` for the start, and
  ``mujoco.mjx.put_model(model)`` for MJX.
  """
  return mujoco.MjModel.from_xml_path(str(scene_path(name)))


def humanoid_path() -> Path:
  """The robot-only MJCF file (no floor, no keyframe)."""
  return ASSETS / "humanoid.xml"


def joint_velocity_limits(model: mujoco.MjModel) -> np.ndarray:
  """``(nu,)`` joint velocity limits [rad/s] of the actuated joints, from the custom numeric.

  Falls back to :data:`JOINT_VELOCITY_LIMITS` when the model has no such numeric.
  """
  try:
    nid = model.numeric("joint_velocity_limit").id
  except KeyError:
    return JOINT_VELOCITY_LIMITS.copy()
  adr, size = model.numeric_adr[nid], model.numeric_size[nid]
  return np.array(model.numeric_data[adr:adr + size])


# --------------------------------------------------------------------------------------
# Offline keyframe generation (not needed at run time).


def _nominal_qpos(model: mujoco.MjModel, posture: Optional[Dict[str, float]] = None) -> np.ndarray:
  q = model.qpos0.copy()
  for name, value in {**NOMINAL_POSTURE, **(posture or {})}.items():
    q[model.jnt_qposadr[model.joint(name).id]] = value
  return q


def _rotvec(R: np.ndarray) -> np.ndarray:
  """Axis-angle vector of a rotation matrix (small angles are all the IK needs)."""
  quat = np.zeros(4)
  mujoco.mju_mat2Quat(quat, R.reshape(-1))
  vel = np.zeros(3)
  mujoco.mju_quat2Vel(vel, quat, 1.0)
  return vel


def solve_keyframe(model: mujoco.MjModel, depth: float = KEYFRAME_DEPTH, iterations: int = 300,
                   posture_weight: float = 1e-2, com_target: Optional[np.ndarray] = None,
                   posture: Optional[Dict[str, float]] = None, verbose: bool = False) -> np.ndarray:
  """Standing-start ``qpos`` (nq,) for a scene, by damped Gauss-Newton inverse kinematics.

  Tasks (weighted least squares): every robot site ``s`` with a world site
  ``target_s`` is placed at the target, ``depth`` [m] below it along its z axis (the
  surface normal); sole sites (names ending in ``_sole``) also take the target's
  orientation, so the soles lie flat; the CoM's ground projection goes to the mean of
  the sole targets (or ``com_target`` (2,)); the pelvis stays upright; and the joints
  are pulled weakly towards :data:`NOMINAL_POSTURE` updated by ``posture`` (joint name
  -> angle [rad]), which is also the start. Contact sites and the CoM are hard tasks,
  the rest acts in their null space. Joint ranges are enforced by clipping.
  """
  data = mujoco.MjData(model)
  q = _nominal_qpos(model, posture)
  site_names = [model.site(i).name for i in range(model.nsite)]
  pairs = [(model.site(s).id, model.site("target_" + s).id) for s in site_names if "target_" + s in site_names]
  mujoco.mj_kinematics(model, data)
  soles = [t for s, t in pairs if site_names[s].endswith("_sole")]
  if com_target is None:
    com_target = np.mean([data.site_xpos[t][:2] for t in soles], axis=0)
  root = int(model.jnt_bodyid[list(model.jnt_type).index(mujoco.mjtJoint.mjJNT_FREE)])
  hinge_dofs = np.array([model.jnt_dofadr[j] for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE])
  hinge_qpos = np.array([model.jnt_qposadr[j] for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE])
  lo = np.array([model.jnt_range[j, 0] for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE])
  hi = np.array([model.jnt_range[j, 1] for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE])
  q_nom = _nominal_qpos(model, posture)[hinge_qpos]
  nv = model.nv
  for it in range(iterations):
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    rows, jacs = [], []
    for s, t in pairs:
      n = data.site_xmat[t].reshape(3, 3)[:, 2]
      jp, jr = np.zeros((3, nv)), np.zeros((3, nv))
      mujoco.mj_jacSite(model, data, jp, jr, s)
      rows.append(data.site_xpos[s] - (data.site_xpos[t] - depth * n))
      jacs.append(jp)
      if site_names[s].endswith("_sole"):
        # world-frame rotation error R_s R_t^T, whose derivative is the angular Jacobian
        R = data.site_xmat[s].reshape(3, 3) @ data.site_xmat[t].reshape(3, 3).T
        rows.append(_rotvec(R))
        jacs.append(jr)
    jc = np.zeros((3, nv))
    mujoco.mj_jacSubtreeCom(model, data, jc, root)
    rows.append(data.subtree_com[root][:2] - com_target)
    jacs.append(jc[:2])
    # pelvis upright: the x and y components of its z axis vanish
    jp, jr = np.zeros((3, nv)), np.zeros((3, nv))
    mujoco.mj_jacBody(model, data, jp, jr, root)
    z = data.xmat[root].reshape(3, 3)[:, 2]
    dz = -np.cross(z, jr.T).T  # d z / dq = omega x z
    rows.append(z[:2])
    jacs.append(dz[:2])
    jpost = np.zeros((len(hinge_dofs), nv))
    jpost[np.arange(len(hinge_dofs)), hinge_dofs] = 1.0
    w = np.sqrt(posture_weight)
    # Contacts and CoM are hard tasks; posture and the upright pelvis act only in their
    # null space, so the keyframe touches its targets exactly.
    r1, J1 = np.concatenate(rows[:-1]), np.concatenate(jacs[:-1])
    r2 = np.concatenate([rows[-1], w * (q[hinge_qpos] - q_nom)])
    J2 = np.concatenate([jacs[-1], w * jpost])
    if verbose and it % 50 == 0:
      print(f"it {it}: task error {np.linalg.norm(r1):.3e}")
    # Joints at a limit that the step would push further are locked (their columns
    # zeroed) and the step recomputed: clipping alone stalls Gauss-Newton there.
    free = np.ones(nv)
    for _ in range(4):
      F = np.diag(free)
      P1 = np.linalg.pinv(J1 @ F, rcond=1e-6)
      dq1 = -F @ P1 @ r1
      N = F @ (np.eye(nv) - P1 @ J1 @ F)
      dq = dq1 + N @ (np.linalg.pinv(J2 @ N, rcond=1e-6) @ (-(r2 + J2 @ dq1)))
      qh = q[hinge_qpos]
      push = ((qh <= lo + 2e-3) & (dq[hinge_dofs] < 0)) | ((qh >= hi - 2e-3) & (dq[hinge_dofs] > 0))
      if not push.any():
        break
      free[hinge_dofs[push]] = 0.0
    # short steps keep Gauss-Newton in the basin of the nominal posture
    dq *= min(1.0, 0.1 / max(np.abs(dq).max(), 1e-12))
    mujoco.mj_integratePos(model, q, dq, 1.0)
    q[hinge_qpos] = np.clip(q[hinge_qpos], lo + 1e-3, hi - 1e-3)
  mujoco.mju_normalize4(q[3:7])
  return q


def _load_without_keyframe(name: str) -> mujoco.MjModel:
  # The keyframe may be stale (or a placeholder) while it is being recomputed.
  text = re.sub(r"<keyframe>.*?</keyframe>", "", scene_path(name).read_text(), flags=re.S)
  return mujoco.MjModel.from_xml_string(text, assets={"humanoid.xml": humanoid_path().read_bytes()})


def _format_qpos(q: np.ndarray) -> str:
  q = np.round(q, 9) + 0.0  # + 0.0 turns -0 into 0
  rows = [q[:7], q[7:19], q[19:]]  # base; legs; chest, head, arms
  return "\n              ".join(" ".join(f"{x:.9g}" for x in row) for row in rows)


def _main(argv=None) -> None:
  """Recomputes the keyframes; ``--write`` stores them in the scene files."""
  import argparse
  parser = argparse.ArgumentParser(description=_main.__doc__)
  parser.add_argument("--write", action="store_true")
  parser.add_argument("scenes", nargs="*", default=list(SCENES))
  args = parser.parse_args(argv)
  for name in args.scenes:
    q = solve_keyframe(_load_without_keyframe(name), posture=SCENE_POSTURE.get(name))
    text = _format_qpos(q)
    print(f"{name}:\n  {text}")
    if args.write:
      path = scene_path(name)
      xml = re.sub(r'<key name="stand" qpos="[^"]*"/>', f'<key name="stand" qpos="{text}"/>', path.read_text())
      path.write_text(xml)


if __name__ == "__main__":
  _main()
