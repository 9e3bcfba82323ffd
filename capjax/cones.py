"""Friction-cone linearization and the map from generator coefficients to the centroidal wrench.

Each contact point's Coulomb cone is inscribed by a pyramid of 4 unit generators,
exactly as the paper's authors did: ``n +- mu/sqrt(2) t1 +- mu/sqrt(2) t2``,
normalized, with ``t2 = n x t1``. The contact force is ``f = G lambda``,
``lambda >= 0``. This module is the one place that knows the linearization, so a
finer cone can replace it without touching the engine.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp

from capjax.types import Contacts, make_contacts

#: Generators per contact point.
N_GENERATORS = 4


def _normalize(x: jax.Array, eps: float = 1e-30) -> jax.Array:
  # Safe norm: a zero vector maps to zero with a finite gradient.
  n2 = jnp.sum(x * x, axis=-1, keepdims=True)
  return x * jax.lax.rsqrt(jnp.maximum(n2, eps))


def first_tangent(normals: jax.Array, tangents: Optional[jax.Array] = None) -> jax.Array:
  """The first tangent ``t1`` of each contact, ``(..., K, 3)``.

  Without given tangents the paper's world-fixed rule applies:
  ``t1 = n x (0, 1, 0)``, or ``n x (1, 0, 0)`` when that vanishes. This rule makes
  the linearized cone depend on the world's yaw; given tangents (projected
  orthogonal to ``n``) make it follow the contact instead.
  """
  n = _normalize(normals)
  if tangents is not None:
    t = tangents - jnp.sum(tangents * n, axis=-1, keepdims=True) * n
    return _normalize(t)
  ey = jnp.array([0.0, 1.0, 0.0], n.dtype)
  ex = jnp.array([1.0, 0.0, 0.0], n.dtype)
  ty = jnp.cross(n, jnp.broadcast_to(ey, n.shape))
  tx = jnp.cross(n, jnp.broadcast_to(ex, n.shape))
  degenerate = jnp.sum(ty * ty, axis=-1, keepdims=True) < 1e-12
  return _normalize(jnp.where(degenerate, tx, ty))


def generators(contacts: Contacts) -> jax.Array:
  """Unit generator directions of each linearized cone, ``(..., K, 4, 3)``."""
  n = _normalize(contacts.normals)
  t1 = first_tangent(n, contacts.tangents)
  t2 = jnp.cross(n, t1)
  k = (contacts.mu / jnp.sqrt(2.0).astype(n.dtype))[..., None, None]
  signs = jnp.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]], n.dtype)
  u = (n[..., None, :] + k * (signs[:, 0, None] * t1[..., None, :] + signs[:, 1, None] * t2[..., None, :]))
  return _normalize(u)


def wrench_matrix(contacts: Contacts, origin: jax.Array) -> jax.Array:
  """The centroidal-wrench columns of all generators, ``(..., 6, 4K)``.

  Column ``j`` is ``[u_j; (p_j - origin) x u_j]``: the force and the moment about
  ``origin`` of a unit force along generator ``j``. Taking moments about the
  initial CoM (not the world origin) keeps float32 accurate far from the origin
  and removes ``c0`` from the LP (the paper's ``m c0 x v`` terms vanish).
  Masked contacts give zero columns, so they can never carry force.

  Args:
    contacts: leading dims ``...``, capacity ``K``.
    origin: ``(..., 3)`` the moment reference point (the initial CoM).
  """
  u = generators(contacts)  # (..., K, 4, 3)
  r = contacts.points - origin[..., None, :]  # (..., K, 3)
  m = jnp.cross(jnp.broadcast_to(r[..., None, :], u.shape), u)
  w = jnp.concatenate([u, m], axis=-1)  # (..., K, 4, 6)
  w = jnp.where(contacts.mask[..., None, None], w, 0.0)
  w = w.reshape(w.shape[:-3] + (-1, 6))
  return jnp.swapaxes(w, -1, -2)


def rectangle_contacts(center, rotation, half_x: float = 0.1, half_y: float = 0.07, mu=0.5) -> Contacts:
  """The 4 corner contacts of a rectangular sole.

  Args:
    center: ``(..., 3)`` the sole centre [m].
    rotation: ``(..., 3, 3)`` the sole's orientation; its third column is the
      contact normal and its first column the sole's x edge.
    half_x, half_y: half sizes of the sole along its x and y edges [m].
    mu: friction coefficient, scalar or ``(...)``.

  Returns:
    :class:`Contacts` with ``K = 4`` (corners counter-clockwise from (+x, +y)),
    tangents along the sole's x edge.
  """
  center = jnp.asarray(center)
  rotation = jnp.asarray(rotation, center.dtype)
  corners = jnp.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]], center.dtype)
  local = jnp.concatenate([corners * jnp.array([half_x, half_y], center.dtype), jnp.zeros((4, 1), center.dtype)], -1)
  points = center[..., None, :] + jnp.einsum("...ij,kj->...ki", rotation, local)
  normals = jnp.broadcast_to(rotation[..., None, :, 2], points.shape)
  tangents = jnp.broadcast_to(rotation[..., None, :, 0], points.shape)
  mu = jnp.asarray(mu, center.dtype)
  mu = jnp.broadcast_to(mu[..., None] if mu.ndim else mu, points.shape[:-1])
  return make_contacts(points, normals, mu, tangents=tangents)


def concat_contacts(*contacts: Contacts) -> Contacts:
  """Joins contact sets along the contact axis (tangents kept if all have them)."""
  tangents = None
  if all(c.tangents is not None for c in contacts):
    tangents = jnp.concatenate([c.tangents for c in contacts], axis=-2)
  return Contacts(
      points=jnp.concatenate([c.points for c in contacts], axis=-2),
      normals=jnp.concatenate([c.normals for c in contacts], axis=-2),
      mu=jnp.concatenate([c.mu for c in contacts], axis=-1),
      mask=jnp.concatenate([c.mask for c in contacts], axis=-1),
      tangents=tangents,
  )
