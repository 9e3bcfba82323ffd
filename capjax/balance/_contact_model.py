"""The contact points of the built-in humanoid in a scene, and the small geometry the sampler uses.

:func:`contact_model` gives a scene's :class:`ContactModel`: ``K`` contact
points fixed in their bodies (``body (K,)``, ``local (K, 3)`` [m]), their world
surface normals ``(K, 3)`` and the friction coefficient :data:`MU`; feet first
(4 sole corners each, right foot first), then the hands. The helpers are plain
NumPy: a quaternion's rotation matrix, a rotation about z, the cross-product
matrix, a 2-D convex hull and a uniform point in a shrunk convex polygon.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Tuple

import mujoco
import numpy as np

from capjax.mjx.scenes import SCENES

#: Friction coefficient of every contact (the scenes' geoms all carry 0.5, the paper's value).
MU = 0.5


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
