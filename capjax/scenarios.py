"""Random multi-contact stances like those of the paper's experiments.

A stance is ``n_contacts`` rectangular soles (0.2 x 0.14 m, 4 corner points
each) placed at random, with the CoM sampled in their bounding box until it is
in static equilibrium and a random CoM velocity. Sampling is rejection-based
and runs in rounds of fixed shape. The static-equilibrium check, the costly
part, runs only on the stances still without a CoM, in chunks of one fixed
size, so it compiles once per ``n_contacts`` (and dtype) whatever ``n``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from capjax.batching import map_chunked
from capjax.capturability import capturability
from capjax.cones import rectangle_contacts
from capjax.types import CentroidalState, Contacts

HALF_X, HALF_Y = 0.1, 0.07
MIN_DISTANCE = 0.3
_MAX_ROUNDS = 500
#: CoM candidates per call of the static check. One size for every ``n``, since each new
#: batch shape costs a compilation of the engine (about 30 s on the 2-core CPU) and a
#: padded chunk of this size about 0.1 s there.
_STATIC_CHUNK = 4096


def _rotation(roll, pitch, yaw):
  cr, sr, cp, sp, cy, sy = jnp.cos(roll), jnp.sin(roll), jnp.cos(pitch), jnp.sin(pitch), jnp.cos(yaw), jnp.sin(yaw)
  one, zero = jnp.ones_like(roll), jnp.zeros_like(roll)
  rz = jnp.stack([jnp.stack([cy, -sy, zero], -1), jnp.stack([sy, cy, zero], -1), jnp.stack([zero, zero, one], -1)], -2)
  ry = jnp.stack([jnp.stack([cp, zero, sp], -1), jnp.stack([zero, one, zero], -1), jnp.stack([-sp, zero, cp], -1)], -2)
  rx = jnp.stack([jnp.stack([one, zero, zero], -1), jnp.stack([zero, cr, -sr], -1), jnp.stack([zero, sr, cr], -1)], -2)
  return rz @ ry @ rx


def _fill(sample, accept, key, shape, max_rounds=_MAX_ROUNDS):
  """Rejection sampling in fixed-shape rounds.

  ``sample(key)`` draws a candidate array with leading dims ``shape``;
  ``accept(x)`` says, per leading index, which candidates to keep. Slots keep the
  first accepted candidate. Returns ``(x, filled)``.
  """
  out, done = None, np.zeros(shape, bool)
  for _ in range(max_rounds):
    key, k = jax.random.split(key)
    x = sample(k)
    ok = np.asarray(accept(x)) & ~done
    okj = jnp.asarray(ok).reshape(shape + (1,) * (x.ndim - len(shape)))
    out = x if out is None else jnp.where(okj, x, out)
    done |= ok
    if done.all():
      break
  return out, done


def random_multi_contact(key, n: int, n_contacts: int, coplanar: bool = False, mu: float = 0.5, mass: float = 75.0,
                         dtype=None) -> CentroidalState:
  """Samples ``n`` random stances of ``n_contacts`` rectangular contacts.

  Contacts: centres uniform in ``[-0.5, 0.5]^2 x [0, 0.5]`` m, pairwise at least
  0.3 m apart (``z = 0`` and flat when ``coplanar``); roll and pitch uniform in
  ``+-2 atan(mu)``, each contact kept only if ``-g`` lies inside its (exact)
  friction cone; yaw uniform. Cones use the paper's world-fixed tangent rule.
  The CoM is uniform in the contact points' bounding box, widened by 0.07 m in
  x and y, from 0.05 m below the lowest to 1.5 m above the highest point,
  resampled until it is in static equilibrium (a stance that admits none after
  a few tries is drawn again). CoM velocity uniform in ``[-1, 1]^3`` m/s.

  Returns:
    A :class:`CentroidalState` with batch ``(n,)`` and ``K = 4 n_contacts``.
  """
  if n < 1 or n_contacts < 1:
    raise ValueError(f"n and n_contacts must be >= 1, got n={n}, n_contacts={n_contacts}")
  dtype = jnp.dtype(dtype or jnp.result_type(float))
  tilt_max = math.atan(mu)
  lo = jnp.array([-0.5, -0.5, 0.0], dtype)
  hi = jnp.array([0.5, 0.5, 0.0 if coplanar else 0.5], dtype)
  per_slot = 8  # CoM candidates per slot and round

  def far_apart(p):
    d = jnp.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1) + jnp.eye(n_contacts) * 1e3
    return jnp.all(d >= MIN_DISTANCE, axis=(1, 2))

  def sample_rpy(k):
    ka, kb = jax.random.split(k)
    rp = jax.random.uniform(ka, (n, n_contacts, 2), dtype, -2 * tilt_max, 2 * tilt_max)
    yaw = jax.random.uniform(kb, (n, n_contacts, 1), dtype, -math.pi, math.pi)
    return jnp.concatenate([jnp.zeros_like(rp) if coplanar else rp, yaw], -1)

  def inside_cone(rpy):
    # For R = Rz Ry Rx the sole normal's z component is cos(roll) cos(pitch).
    return jnp.cos(rpy[..., 0]) * jnp.cos(rpy[..., 1]) >= math.cos(tilt_max)

  com = contacts = None
  done = np.zeros(n, bool)
  for _ in range(_MAX_ROUNDS):
    key, k_pos, k_rot, k_com = jax.random.split(key, 4)
    centers, _ = _fill(lambda k: jax.random.uniform(k, (n, n_contacts, 3), dtype, lo, hi), far_apart, k_pos, (n,))
    rpy, _ = _fill(sample_rpy, inside_cone, k_rot, (n, n_contacts))
    soles = rectangle_contacts(centers, _rotation(rpy[..., 0], rpy[..., 1], rpy[..., 2]), HALF_X, HALF_Y, mu)
    cand = Contacts(points=soles.points.reshape(n, -1, 3), normals=soles.normals.reshape(n, -1, 3),
                    mu=soles.mu.reshape(n, -1), mask=soles.mask.reshape(n, -1), tangents=None)
    pmin = cand.points.min(axis=1) - jnp.array([0.07, 0.07, 0.05], dtype)
    pmax = cand.points.max(axis=1) + jnp.array([0.07, 0.07, 1.5], dtype)
    host = {"points": cand.points, "normals": cand.normals, "mu": cand.mu, "mask": cand.mask}
    host = {k: np.asarray(v) for k, v in host.items()}

    def sample_com(k):
      u = jax.random.uniform(k, (n, per_slot, 3), dtype)
      return pmin[:, None] + u * (pmax - pmin)[:, None]

    c_try, ok = None, np.zeros(n, bool)
    for _ in range(4):
      k_com, k = jax.random.split(k_com)
      c = sample_com(k)
      # Only stances still without a CoM are judged: the others' picks are never used.
      first = _first_static(np.asarray(c), np.flatnonzero(~ok & ~done), host)
      pick = jnp.asarray(np.maximum(first, 0))
      got = first >= 0
      c_pick = c[jnp.arange(n), pick]
      c_try = c_pick if c_try is None else jnp.where(jnp.asarray(got)[:, None], c_pick, c_try)
      ok |= got
      if (ok | done).all():
        break
    new = ok & ~done
    newj = jnp.asarray(new)
    if com is None:
      com, contacts = c_try, cand
    else:
      com = jnp.where(newj[:, None], c_try, com)
      contacts = jax.tree_util.tree_map(
          lambda a, b: None if a is None else jnp.where(newj.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
          cand, contacts, is_leaf=lambda x: x is None)
    done |= new
    if done.all():
      break
  if not done.all():
    raise RuntimeError(f"could not sample {int((~done).sum())} of {n} stances in {_MAX_ROUNDS} rounds")
  com_vel = jax.random.uniform(key, (n, 3), dtype, -1.0, 1.0)
  return CentroidalState(com=com, com_vel=com_vel, mass=jnp.full((n,), mass, dtype), contacts=contacts)


def _first_static(c: np.ndarray, rows: np.ndarray, host: dict) -> np.ndarray:
  """``(n,)``: the first static one of the CoM candidates ``c`` ``(n, slots, 3)`` of stances ``rows``; -1: none.

  ``host``: the stances' contacts as host arrays (``points``, ``normals``, ``mu``, ``mask``, leading dim ``n``).
  """
  n, per_slot = c.shape[:2]
  first = np.full(n, -1)
  # Candidate j is judged only where 0..j-1 were not static (half the work on large batches), until
  # the candidates left fit in one chunk: then all at once.
  for j in range(per_slot):
    if not rows.size:
      break
    slots = 1 if rows.size * (per_slot - j) > _STATIC_CHUNK else per_slot - j
    arrays = {k: np.repeat(v[rows], slots, axis=0) for k, v in host.items()}
    arrays["com"] = c[rows, j:j + slots].reshape(-1, 3)
    static = _static_chunked(arrays).reshape(-1, slots)
    hit = static.any(axis=1)
    first[rows[hit]] = j + np.argmax(static[hit], axis=1)
    rows = rows[~hit]
    if slots > 1:
      break
  return first


def _static_chunked(arrays: dict) -> np.ndarray:
  """:func:`static_equilibrium` of flat host arrays (``com``, ``points``, ...; leading dim ``m``).

  Every device call gets exactly ``_STATIC_CHUNK`` candidates (small batches are
  padded with copies of their last one), so one program serves every ``m``.
  """
  def judge(com, points, normals, mu, mask):
    contacts = Contacts(points=points, normals=normals, mu=mu, mask=mask, tangents=None)
    return {"static": static_equilibrium(com, contacts)}

  return map_chunked(judge, arrays, chunk_size=_STATIC_CHUNK, pad_small=True)["static"]


def static_equilibrium(com, contacts: Contacts, gravity=(0.0, 0.0, -9.81)) -> jax.Array:
  """Whether the CoM at ``com`` ``(..., 3)`` can stand still on ``contacts`` (one LP)."""
  com = jnp.asarray(com)
  return capturability(com, jnp.zeros_like(com), contacts, None, gravity).capturable
