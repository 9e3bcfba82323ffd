"""From MJX simulation data to the engine's :class:`capjax.CentroidalState`.

:func:`centroidal_state` reads a (possibly batched) ``mjx.Data`` after
``mjx.forward`` / ``mjx.step``: the robot's centre of mass, its velocity, its
mass, and the robot-environment contacts of ``data.contact`` packed into a fixed
capacity. Everything is pure JAX (no host round trip), so it runs under
``jax.jit`` and ``jax.vmap`` and its output feeds :func:`capjax.capturability`
directly.

The robot is the kinematic tree whose root body carries a free joint (the first
one, unless ``root`` is given); every other body (world, static blocks, walls,
other free objects) is the environment. The model's topology (``body_rootid``,
``geom_bodyid``, ``jnt_type``) is static numpy in ``mjx.Model``, so these masks
are computed once at trace time.
"""

from __future__ import annotations

from typing import Optional, Tuple, Union

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from capjax.types import CentroidalState, Contacts

#: Default distance [m] under which a contact counts as active: a point a hair
#: off the surface (MuJoCo's soft contacts make feet at rest sink ~0.1 mm and
#: bob by as much) still supports the robot for the capturability question.
DEFAULT_MARGIN = 1e-3

_FREE = int(mujoco.mjtJoint.mjJNT_FREE)


def root_body(model, root: Optional[int] = None) -> int:
  """Id of the robot's root body: the body of the model's first free joint.

  Args:
    model: ``mujoco.MjModel`` or ``mjx.Model``.
    root: an explicit body id (returned as is, after a range check).
  """
  if root is not None:
    if not 0 < int(root) < int(model.nbody):
      raise ValueError(f"root body {root} out of range 1..{int(model.nbody) - 1}")
    return int(root)
  jnt_type = np.asarray(model.jnt_type)
  free = np.flatnonzero(jnt_type == _FREE)
  if free.size == 0:
    raise ValueError("the model has no free joint; pass root= (the robot's root body id)")
  return int(np.asarray(model.jnt_bodyid)[free[0]])


def robot_bodies(model, root: Optional[int] = None) -> np.ndarray:
  """``(nbody,)`` bool: the bodies of the robot's tree (those whose top ancestor is the root)."""
  r = root_body(model, root)
  rootid = np.asarray(model.body_rootid)
  return rootid == rootid[r]


def robot_geoms(model, root: Optional[int] = None) -> np.ndarray:
  """``(ngeom,)`` bool: the geoms attached to a robot body."""
  return robot_bodies(model, root)[np.asarray(model.geom_bodyid)]


def _impl_field(data, name: str):
  # mjx >= 3.3 keeps the JAX-implementation fields (contact, ...) under data._impl;
  # reading them off data directly still works but warns.
  impl = getattr(data, "_impl", None)
  if impl is not None and hasattr(impl, name):
    return getattr(impl, name)
  return getattr(data, name)


def com_state(model, data, root: Optional[int] = None) -> Tuple[jax.Array, jax.Array, jax.Array]:
  """The robot's centre of mass, its velocity and its mass.

  Args:
    model: ``mjx.Model`` (or ``mujoco.MjModel``).
    data: ``mjx.Data`` after ``mjx.forward`` (positions and velocities computed),
      leading batch dims ``...`` allowed.
    root: the robot's root body id (default: :func:`root_body`).

  Returns:
    ``com (..., 3)`` [m]: the mass-weighted mean of the robot bodies' CoMs
    (``xipos``), equal to MuJoCo's ``subtree_com[root]``; ``com_vel (..., 3)``
    [m/s]: total linear momentum over total mass, from each body's CoM velocity
    ``cvel_lin + omega x (xipos - subtree_com[root])`` (``cvel`` is a spatial
    velocity taken at ``subtree_com`` of the body's tree root); ``mass ()`` [kg].
  """
  r = root_body(model, root)
  idx = np.flatnonzero(robot_bodies(model, r))
  m = jnp.asarray(model.body_mass)[idx]  # (B,)
  mass = jnp.sum(m)
  xipos = data.xipos[..., idx, :]  # (..., B, 3)
  com = jnp.einsum("b,...bi->...i", m, xipos) / mass
  cvel = data.cvel[..., idx, :]  # (..., B, 6): [angular; linear at subtree_com[root]]
  ref = data.subtree_com[..., r, None, :]
  v = cvel[..., 3:] + jnp.cross(cvel[..., :3], xipos - ref)
  com_vel = jnp.einsum("b,...bi->...i", m, v) / mass
  return com, com_vel, mass


def extract_contacts(model, data, *, max_contacts: Optional[int] = None, margin: float = DEFAULT_MARGIN,
                     root: Optional[int] = None, contact_tangents: bool = False) -> Tuple[Contacts, jax.Array]:
  """The robot-environment contacts of ``data.contact`` in a fixed capacity.

  A slot of MJX's (static-size) contact list is active when its two geoms are
  one robot geom and one environment geom and ``dist <= margin``. Normals are
  MuJoCo's frame normal (which points from geom1 to geom2), flipped where geom1
  is the robot's, so that they point from the environment into the robot; mu is
  the pair's ``friction[0]`` (MuJoCo's default: the larger of the two geoms').

  Args:
    model: ``mjx.Model`` (or ``mujoco.MjModel``).
    data: ``mjx.Data`` after collision (``mjx.forward`` / ``mjx.step``), leading
      batch dims ``...`` allowed.
    max_contacts: capacity ``K`` (static). ``None``: the size of MJX's contact
      list (nothing is ever dropped). When more than ``K`` are active, the
      ``K`` deepest (smallest ``dist``) are kept.
    margin: activity threshold on ``dist`` [m].
    root: the robot's root body id (default: :func:`root_body`).
    contact_tangents: also return MuJoCo's first frame tangent as
      ``Contacts.tangents`` (orients the friction pyramids like MuJoCo's
      pyramidal cone); ``False`` keeps the paper's world-fixed rule.

  Returns:
    ``(contacts, n_dropped)``: :class:`capjax.Contacts` with leading dims ``...``
    and capacity ``K``, inactive slots masked (points zero, normals +z); and
    ``n_dropped (...)`` int32, the active contacts that did not fit.
  """
  con = _impl_field(data, "contact")
  geom_robot = jnp.asarray(robot_geoms(model, root))
  dist = con.dist  # (..., C)
  n_slots = dist.shape[-1]
  k = n_slots if max_contacts is None else int(max_contacts)
  if k < 1:
    raise ValueError(f"max_contacts must be >= 1, got {max_contacts}")
  batch = dist.shape[:-1]
  dt = data.qpos.dtype
  if n_slots == 0:
    contacts = Contacts(points=jnp.zeros(batch + (k, 3), dt), normals=jnp.zeros(batch + (k, 3), dt).at[..., 2].set(1.0),
                        mu=jnp.zeros(batch + (k,), dt), mask=jnp.zeros(batch + (k,), bool),
                        tangents=jnp.zeros(batch + (k, 3), dt).at[..., 0].set(1.0) if contact_tangents else None)
    return contacts, jnp.zeros(batch, jnp.int32)
  g1_robot = geom_robot[con.geom[..., 0]]
  g2_robot = geom_robot[con.geom[..., 1]]
  active = (g1_robot != g2_robot) & (dist <= margin)
  sign = jnp.where(g1_robot, -1.0, 1.0).astype(dt)[..., None]
  normals = sign * con.frame[..., 0, :]
  tangents = sign * con.frame[..., 1, :]
  points, mu = con.pos, con.friction[..., 0]
  n_active = jnp.sum(active, axis=-1, dtype=jnp.int32)
  if k < n_slots:
    # The k deepest active contacts: inactive slots score -inf and sort last.
    score = jnp.where(active, -dist, -jnp.inf)
    _, idx = jax.lax.top_k(score, k)
    g1 = lambda x: jnp.take_along_axis(x, idx, axis=-1)
    g3 = lambda x: jnp.take_along_axis(x, idx[..., None], axis=-2)
    active, mu = g1(active), g1(mu)
    points, normals, tangents = g3(points), g3(normals), g3(tangents)
  elif k > n_slots:
    pad = k - n_slots
    p1 = lambda x: jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, pad)])
    p3 = lambda x: jnp.pad(x, [(0, 0)] * (x.ndim - 2) + [(0, pad), (0, 0)])
    active, mu = p1(active), p1(mu)
    points, normals, tangents = p3(points), p3(normals), p3(tangents)
  keep = active[..., None]
  contacts = Contacts(points=jnp.where(keep, points, 0.0).astype(dt),
                      normals=jnp.where(keep, normals, jnp.array([0.0, 0.0, 1.0], dt)).astype(dt),
                      mu=jnp.where(active, mu, 0.0).astype(dt), mask=active,
                      tangents=jnp.where(keep, tangents, jnp.array([1.0, 0.0, 0.0], dt)).astype(dt)
                      if contact_tangents else None)
  n_dropped = n_active - jnp.sum(active, axis=-1, dtype=jnp.int32)
  return contacts, n_dropped


def centroidal_state(model, data, *, max_contacts: Optional[int] = None, margin: float = DEFAULT_MARGIN,
                     root: Optional[int] = None, contact_tangents: bool = False,
                     return_dropped: bool = False) -> Union[CentroidalState, Tuple[CentroidalState, jax.Array]]:
  """The robot's :class:`capjax.CentroidalState` from MJX data.

  Args:
    model: ``mjx.Model`` (or ``mujoco.MjModel``); its topology is static.
    data: ``mjx.Data`` after ``mjx.forward`` or ``mjx.step`` (kinematics,
      ``cvel`` and collisions computed), leading batch dims ``...`` allowed
      (or map it with ``jax.vmap``).
    max_contacts: contact capacity ``K`` (static); see :func:`extract_contacts`.
    margin: contacts with ``dist <= margin`` [m] are active.
    root: the robot's root body id; default the body of the first free joint.
    contact_tangents: pass MuJoCo's contact-frame tangents to the engine.
    return_dropped: also return ``n_dropped (...)`` int32, the active contacts
      beyond ``max_contacts`` (the shallowest ones are dropped).

  Returns:
    A :class:`capjax.CentroidalState` with ``com (..., 3)`` [m], ``com_vel
    (..., 3)`` [m/s], ``mass (...)`` [kg] and ``contacts`` of capacity ``K``
    (or ``(state, n_dropped)``).
  """
  com, com_vel, mass = com_state(model, data, root)
  contacts, n_dropped = extract_contacts(model, data, max_contacts=max_contacts, margin=margin, root=root,
                                         contact_tangents=contact_tangents)
  state = CentroidalState(com=com, com_vel=com_vel, mass=jnp.broadcast_to(mass, com.shape[:-1]).astype(com.dtype),
                          contacts=contacts)
  return (state, n_dropped) if return_dropped else state
