"""The engine's inputs: argument checks and casts at the API boundary, and per-state validity inside the program.

A caller's mistake that its values show where they are concrete (a negative
mass, a zero normal, a zero gravity) raises at the boundary (:func:`checked`).
Inside a traced pipeline such values are data: :func:`invalid` marks those
states (``Status.INVALID_INPUT``, ``Status.NO_CONTACT``) and makes their
arithmetic safe, so one bad state never fails a batch.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from capjax.execution import Execution
from capjax.types import CentroidalState, Config, Contacts


def invalid(com, com_vel, contacts: Contacts, gravity):
  """``(bad, no_contact, com, com_vel, contacts, gravity)``: per-state flags and the inputs made safe.

  ``bad`` ``(B,)``: ``Status.INVALID_INPUT`` (non-finite values, mu <= 0 or a
  zero normal on an active contact, zero gravity); ``no_contact`` ``(B,)``:
  ``Status.NO_CONTACT`` (no active contact). Non-finite values are zeroed.
  """
  fin = lambda x: jnp.all(jnp.isfinite(x), axis=-1)
  bad = ~(fin(com) & fin(com_vel))
  active = contacts.mask
  pts_ok = fin(contacts.points) & fin(contacts.normals) & jnp.isfinite(contacts.mu)
  nonzero = lambda x: jnp.sum(x * x, axis=-1) > 1e-18
  pts_ok = pts_ok & nonzero(contacts.normals)
  bad = bad | jnp.any(active & ~pts_ok, axis=-1) | jnp.any(active & (contacts.mu <= 0), axis=-1)
  # Per state: one state's bad gravity must not mark the whole batch invalid, and a zero
  # gravity (g_hat = 0 / 0) must be a status, not NaN pivots and a made-up label.
  g_ok = fin(gravity) & nonzero(gravity)
  no_contact = ~jnp.any(active, axis=-1)
  bad = bad | ~g_ok
  clean = lambda x: jnp.where(jnp.isfinite(x), x, 0.0)
  contacts = Contacts(points=clean(contacts.points), normals=clean(contacts.normals), mu=clean(contacts.mu),
                      mask=contacts.mask, tangents=None if contacts.tangents is None else clean(contacts.tangents))
  # A stand-in keeps the invalid states' arithmetic (and its derivatives) finite.
  gravity = jnp.where(g_ok[:, None], gravity, jnp.array([0.0, 0.0, -1.0], gravity.dtype))
  return bad, no_contact, clean(com), clean(com_vel), contacts, gravity


def _concrete(x) -> bool:
  return not isinstance(x, jax.core.Tracer)


def check_values(contacts: Contacts, mass, gravity=None) -> None:
  """Errors for values that can only be a caller's mistake (where values are concrete).

  Non-finite numbers are not errors here: inside a pipeline they are data, and
  such states get ``Status.INVALID_INPUT``.
  """
  if mass is not None and _concrete(mass):
    m = np.asarray(mass)
    if np.any(np.isfinite(m) & (m <= 0)):
      raise ValueError(f"mass must be > 0, got min {m[np.isfinite(m)].min()}")
  if _concrete(contacts.mu) and _concrete(contacts.mask):
    mu = np.asarray(contacts.mu)
    active = np.broadcast_to(np.asarray(contacts.mask), mu.shape)
    if np.any(active & np.isfinite(mu) & (mu < 0)):
      raise ValueError(f"contacts.mu must be >= 0 (friction coefficients), got min {mu[active].min()}")
  if _concrete(contacts.normals) and _concrete(contacts.mask):
    n = np.linalg.norm(np.asarray(contacts.normals), axis=-1)
    active = np.broadcast_to(np.asarray(contacts.mask), n.shape)
    if np.any(active & np.isfinite(n) & (n < 1e-9)):
      raise ValueError("contacts.normals has zero-length normals on active contacts "
                       f"(first at index {tuple(int(i) for i in np.argwhere(active & (n < 1e-9))[0])}); "
                       "normals are normalized by capjax but must not vanish")
  if gravity is not None and _concrete(gravity) and np.shape(gravity)[-1:] == (3,):  # shapes: checked later
    g = np.linalg.norm(np.asarray(gravity, float), axis=-1)
    if np.any(np.isfinite(g) & (g < 1e-9)):
      raise ValueError("gravity must not vanish (the algorithm decelerates against it); got a zero vector"
                       + (f" at batch index {tuple(int(i) for i in np.argwhere(g < 1e-9)[0])}" if g.ndim else ""))


def checked(com, com_vel, contacts: Optional[Contacts], mass, gravity, config: Config, execution: Execution):
  """:func:`capturability`'s argument checks and casts, on shapes and dtypes (and concrete values).

  Returns ``((com, com_vel, contacts, gravity, mass), batch, dtype)``: the
  arguments of :func:`capjax.capturability._flatten`, the broadcast batch shape and
  the program's float dtype. Traces nothing, so :func:`capjax.label_sharded`
  gets the same errors and batch shape without tracing the engine.
  """
  if isinstance(com, CentroidalState):
    state = com
    com, com_vel, contacts, mass = state.com, state.com_vel, state.contacts, state.mass
  if com_vel is None or contacts is None:
    raise TypeError("capturability needs com, com_vel and contacts (or one CentroidalState)")
  if not (config.angular_momentum_rate_max >= 0 and np.isfinite(config.angular_momentum_rate_max)):
    raise ValueError(f"Config.angular_momentum_rate_max must be finite and >= 0, got "
                     f"{config.angular_momentum_rate_max}")
  if config.angular_momentum_rate_max > 0 and mass is None:
    raise ValueError("Config.angular_momentum_rate_max (a flywheel) needs the mass: the bound is in N m")
  execution.check()
  # Only metadata here (dtypes, shapes) and no eager jnp op, each of which is a
  # dispatch of its own (these checks and casts cost 450 us per call eagerly,
  # more than the engine at batch 1): jax arrays are cast inside the jitted
  # program, other inputs on the host (as_array).
  for name, x in (("com", com), ("com_vel", com_vel), ("contacts.points", contacts.points),
                  ("contacts.normals", contacts.normals), ("contacts.mu", contacts.mu)):
    kind = dtype_of(x)
    if jnp.issubdtype(kind, jnp.complexfloating) or kind == jnp.bool_:
      raise TypeError(f"{name} must be real numbers, got dtype {kind}")
  dt = dtype_of(com)
  if not jnp.issubdtype(dt, jnp.floating):
    dt = jnp.dtype(jnp.result_type(float))
  check_values(contacts, mass, gravity)
  for name, x in (("com", com), ("com_vel", com_vel), ("gravity", gravity)):
    if np.ndim(x) < 1 or np.shape(x)[-1] != 3:
      raise ValueError(f"{name} must have shape (..., 3), got {np.shape(x)}")
  for name in ("points", "normals"):
    x = getattr(contacts, name)
    if np.ndim(x) < 2 or np.shape(x)[-1] != 3:
      raise ValueError(f"contacts.{name} must have shape (..., K, 3), got {np.shape(x)}")
  points, normals, mu, mask = (np.shape(getattr(contacts, f)) for f in ("points", "normals", "mu", "mask"))
  k = points[-2]
  if k == 0:
    raise ValueError("contacts must hold at least one point slot (K >= 1); mask unused slots instead")
  if normals[-2] != k or mu[-1:] != (k,) or mask[-1:] != (k,):
    raise ValueError(f"contacts fields disagree on K: points {points}, normals {normals}, mu {mu}, mask {mask}")
  shapes = [np.shape(com)[:-1], np.shape(com_vel)[:-1], points[:-2], normals[:-2], mu[:-1], mask[:-1],
            np.shape(gravity)[:-1]]
  if mass is not None:
    shapes.append(np.shape(mass))
  try:
    batch = jnp.broadcast_shapes(*shapes)
  except ValueError as e:
    raise ValueError(f"batch shapes of com, com_vel, contacts, gravity and mass do not broadcast: {shapes}") from e
  contacts = Contacts(points=as_array(contacts.points, dt), normals=as_array(contacts.normals, dt),
                      mu=as_array(contacts.mu, dt), mask=as_array(contacts.mask, bool),
                      tangents=None if contacts.tangents is None else as_array(contacts.tangents, dt))
  mass = np.ones((), dt) if mass is None else as_array(mass, dt)
  return (as_array(com, dt), as_array(com_vel, dt), contacts, as_array(gravity, dt), mass), tuple(batch), dt


def dtype_of(x) -> np.dtype:
  # The dtype jnp.asarray(x) would have, without converting x.
  return jax.dtypes.canonicalize_dtype(x.dtype if hasattr(x, "dtype") else np.asarray(x).dtype)


def as_array(x, dtype):
  # jax arrays (and tracers) pass as they are, cast in the program; anything else becomes a NumPy array of
  # the program's dtype on the host, so the jit signature is the same whichever kind the caller passes.
  return x if isinstance(x, jax.Array) else np.asarray(x, dtype)
