"""The pytrees that flow through capjax.

Every array field documents its meaning, its unit and its shape. Leading batch
dimensions are written ``...``; ``K`` is the contact-point capacity.

Data flows one way: a state (from random scenarios or an MJX rollout) becomes a
:class:`CentroidalState`, the engine (:func:`capjax.capturability`) turns it into
a :class:`Result`, and tools above read results.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, Optional

import jax
import jax.numpy as jnp



#: Standard gravity [m/s^2], the default ``gravity`` of the engine, the baselines and the studies.
GRAVITY = (0.0, 0.0, -9.81)


def _pytree(cls):
  """Registers a frozen dataclass as a pytree whose every field is a leaf."""
  cls = dataclasses.dataclass(frozen=True)(cls)
  fields = [f.name for f in dataclasses.fields(cls)]
  return jax.tree_util.register_dataclass(cls, data_fields=fields, meta_fields=[])


class Status(enum.IntEnum):
  """How the capturability algorithm ended for one state (``Result.status``).

  The names follow the decision tree of Fig. 3 of the paper.
  """

  #: C1: the minimum acceleration became non-negative with a non-negative slope
  #: while the CoM still moved: it can no longer decelerate. Not capturable.
  C1 = 1
  #: C2: no feasible CoM acceleration at the current position (the right end of
  #: the (alpha, ddalpha) polygon, or no contact force at all). Not capturable.
  C2 = 2
  #: C3.1: the CoM stopped inside the static-equilibrium interval. Capturable.
  C3_1 = 3
  #: C3.2.1: max-deceleration stopped the CoM before the static interval, but
  #: the max-acceleration trajectory reaches it. Capturable.
  C3_2_1 = 4
  #: C3.2.2: even max-acceleration stops before the static interval. Not
  #: capturable.
  C3_2_2 = 5
  #: C3.3: the CoM stopped beyond the static interval (e.g. hanging below the
  #: contacts), and ``Config.max_reversals`` restarts with the velocity reversed
  #: (the paper's suggestion, see C3_3_CAPTURABLE) did not settle it. The label
  #: is unknown; capjax reports ``capturable=False``.
  C3_3 = 6
  #: The deceleration along the velocity is unbounded (the velocity points into
  #: the support): the CoM stops at once, and the start is statically
  #: balanced. Capturable, margin = ``Config.max_margin``.
  UNBOUNDED_DECELERATION = 7
  #: Zero CoM velocity: ``capturable`` says whether the CoM is in static
  #: equilibrium. Margin 0.
  ZERO_VELOCITY = 8
  #: The CoM stopped, but no point of its line of motion is in static
  #: equilibrium. Not capturable.
  NO_STATIC_REGION = 9
  #: The pivot or step cap of ``Config`` was reached before a verdict. Not
  #: capturable (the label is unknown); outputs are finite.
  MAX_ITERATIONS = 10
  #: The input was not finite, or had mu <= 0 or a zero normal on an active
  #: contact, mass <= 0 or a zero gravity. Not capturable, margin 0.
  INVALID_INPUT = 11
  #: C3.3 settled: from the stop beyond the static interval, the restart with
  #: the velocity reversed (every feasible acceleration there points back)
  #: applies the least acceleration towards the interval and the largest
  #: deceleration inside it, and stops inside it. Capturable; margin
  #: ``-ddalpha_min`` of the reversed walk at its stop.
  C3_3_CAPTURABLE = 12
  #: C3.3 settled the other way: the reversed walk ends in C1 or C2 (margin
  #: ``-dalpha`` there) or stops short of the interval (margin 0).
  C3_3_NOT_CAPTURABLE = 13
  #: No active contact: the robot is airborne (e.g. every contact masked
  #: off). Not capturable, margin 0. (Non-finite inputs and the other
  #: errors of INVALID_INPUT take precedence.)
  NO_CONTACT = 14


@_pytree
class Contacts:
  """Contact points with linearized Coulomb friction cones.

  Attributes:
    points: ``(..., K, 3)`` contact positions in the world frame [m].
    normals: ``(..., K, 3)`` contact normals, pointing from the environment into
      the robot. Normalized by the engine.
    mu: ``(..., K)`` friction coefficients [-].
    mask: ``(..., K)`` bool; ``False`` slots are ignored, so a fixed capacity ``K``
      can hold a varying number of real contacts.
    tangents: ``(..., K, 3)`` or ``None``: the first tangent direction of each
      contact, used to orient its friction pyramid. ``None`` selects the
      paper's world-fixed rule (see :mod:`capjax.cones`).
  """

  points: jax.Array
  normals: jax.Array
  mu: jax.Array
  mask: jax.Array
  tangents: Optional[jax.Array] = None

  @property
  def capacity(self) -> int:
    """K, the number of contact slots."""
    return self.points.shape[-2]


def make_contacts(points, normals, mu=0.5, mask=None, tangents=None) -> Contacts:
  """Builds :class:`Contacts`, broadcasting a scalar ``mu`` and a missing ``mask``."""
  points = jnp.asarray(points)
  normals = jnp.asarray(normals, dtype=points.dtype)
  shape = points.shape[:-1]
  mu = jnp.broadcast_to(jnp.asarray(mu, dtype=points.dtype), shape)
  mask = jnp.ones(shape, bool) if mask is None else jnp.broadcast_to(jnp.asarray(mask, bool), shape)
  if tangents is not None:
    tangents = jnp.asarray(tangents, dtype=points.dtype)
  return Contacts(points=points, normals=normals, mu=mu, mask=mask, tangents=tangents)


@_pytree
class CentroidalState:
  """The point-mass state that the engine judges.

  Attributes:
    com: ``(..., 3)`` centre-of-mass position in the world frame [m].
    com_vel: ``(..., 3)`` centre-of-mass velocity [m/s].
    mass: ``(...)`` total mass [kg]. The point-mass verdict does not depend on it
      (forces scale with it); it is carried for force outputs and checks.
    contacts: the :class:`Contacts` of the state, leading dims ``...``.
  """

  com: jax.Array
  com_vel: jax.Array
  mass: jax.Array
  contacts: Contacts


@_pytree
class Result:
  """What :func:`capjax.capturability` returns for each state.

  Attributes:
    capturable: ``(...)`` bool: can the CoM stop without moving the contacts?
    margin: ``(...)`` the capturability margin of Section III-D. Capturable:
      ``-ddalpha_min`` at the stop [m/s^2], >= 0 (``Config.max_margin`` for
      unbounded deceleration). Not capturable: ``-dalpha`` at termination
      [m/s], <= 0. ``0`` for ZERO_VELOCITY, C3.2.2, C3.3, NO_STATIC_REGION,
      MAX_ITERATIONS, INVALID_INPUT and NO_CONTACT.
    status: ``(...)`` int32, a :class:`Status` value.
    alpha_end: ``(...)`` distance travelled along the initial velocity
      direction ``v`` when the algorithm ended [m].
    dalpha_end: ``(...)`` speed along ``v`` when it ended [m/s].
    final_com: ``(..., 3)`` ``com + alpha_end * v`` [m].
    final_com_vel: ``(..., 3)`` ``dalpha_end * v`` [m/s].
    stop_time: ``(...)`` time from the initial state to the end [s].
    s_min, s_max: ``(...)`` the static-equilibrium interval along ``v`` [m]
      (Appendix A), +-``Config.max_alpha`` where unbounded. Only computed when
      the CoM stopped (C3); ``0`` otherwise.
    n_pivots: ``(...)`` int32 simplex pivots spent on this state.
    n_pieces: ``(...)`` int32 linear pieces integrated.
  """

  capturable: jax.Array
  margin: jax.Array
  status: jax.Array
  alpha_end: jax.Array
  dalpha_end: jax.Array
  final_com: jax.Array
  final_com_vel: jax.Array
  stop_time: jax.Array
  s_min: jax.Array
  s_max: jax.Array
  n_pivots: jax.Array
  n_pieces: jax.Array


#: The fields of :class:`capjax.Execution` that :class:`Config` still accepts (deprecated aliases).
_EXECUTION_ALIASES = ("chunk_size", "compact", "compact_levels", "kernel_block", "kernel_warps")


@dataclasses.dataclass(frozen=True)
class Config:
  """Static settings of the algorithm: what changes the answer (hashable: a jit static argument).

  How the engine runs (chunks, tail compaction, loop kernels) is
  :class:`capjax.Execution`, passed beside it.

  Attributes:
    max_iterations: cap on each stage's loop (walk, static interval, walk
      back, margin): each iteration is one simplex pivot or one integrated
      linear piece. A state that needs more ends with ``Status.MAX_ITERATIONS``.
    max_pieces: cap on the linear pieces of ddalpha_min one walk may
      integrate (their bases are kept for the derivatives). More also gives
      ``Status.MAX_ITERATIONS``.
    max_reversals: restarts with the velocity reversed allowed for C3.3
      (each one a walk of its own); 0 reports every C3.3 as such.
    zero_velocity_tol: speeds at or below this [m/s] count as zero velocity.
    feasibility_tol: primal / dual feasibility tolerance of the simplex,
      relative to the problem scale (|g|). ``None``: 1e-9 in float64, 1e-5 in
      float32.
    max_margin: the margin reported for unbounded deceleration [m/s^2].
    max_alpha: stands for an unbounded end of a linear piece or of the static
      interval [m].
    bland_after: consecutive degenerate pivots after which the pivot rule
      switches from Dantzig's to Bland's (anti-cycling).
    angular_momentum_rate_max: beyond the paper: a bound [N m] on each
      component of the rate of change of the centroidal angular momentum
      while the CoM decelerates (a flywheel, the extension the paper's
      Sec. V-D and VI call for). 0 (default) is the paper's model, constant
      angular momentum. The bound enters each LP (25) as 8 columns, the
      vertices of the box of rates, and a 7th row that makes their weights a
      convex combination; the static interval keeps the paper's LP, since a
      flywheel cannot hold a torque at rest forever. Needs ``mass``.
    chunk_size, compact, compact_levels, kernel_block, kernel_warps:
      deprecated aliases of the :class:`capjax.Execution` fields of the same
      names, still accepted: a value set here fills the one an ``Execution``
      leaves ``None``. ``None``: not set.
  """

  max_iterations: int = 120
  max_pieces: int = 24
  max_reversals: int = 2
  zero_velocity_tol: float = 1e-9
  feasibility_tol: Optional[float] = None
  max_margin: float = 1e3
  max_alpha: float = 1e6
  bland_after: int = 4
  angular_momentum_rate_max: float = 0.0
  chunk_size: Optional[int] = None
  compact: Optional[int] = None
  compact_levels: Optional[int] = None
  kernel_block: Optional[int] = None
  kernel_warps: Optional[int] = None

  @property
  def flywheel(self) -> bool:
    """Whether the model has a flywheel (``angular_momentum_rate_max > 0``)."""
    return self.angular_momentum_rate_max > 0

  def tol(self, dtype: Any) -> float:
    """The simplex's feasibility tolerance in force for ``dtype``."""
    if self.feasibility_tol is not None:
      return self.feasibility_tol
    return 1e-9 if jnp.dtype(dtype) == jnp.float64 else 1e-5

  def split(self, execution=None):
    """``(config, execution)``: this config without its execution aliases, ``execution`` filled from them.

    ``execution`` (default ``Execution()``) keeps the fields it sets; its
    ``None`` fields take this config's aliases.
    """
    from capjax.execution import Execution
    execution = Execution() if execution is None else execution
    aliases = {f: getattr(self, f) for f in _EXECUTION_ALIASES if getattr(self, f) is not None}
    if not aliases:
      return self, execution
    filled = {f: v for f, v in aliases.items() if getattr(execution, f) is None}
    return dataclasses.replace(self, **{f: None for f in aliases}), dataclasses.replace(execution, **filled)

  # Deprecated: the execution settings' methods, for callers that still read them from a Config.
  def kernel(self, dtype: Any = None, backend: Optional[str] = None) -> int:
    """Deprecated alias of :meth:`capjax.Execution.kernel` (with this config's aliases and flywheel)."""
    return self.split()[1].kernel(dtype, backend, self.flywheel)

  def compact_sizes(self, chunk: int, total: Optional[int] = None) -> tuple:
    """Deprecated alias of :meth:`capjax.Execution.compact_sizes`."""
    return self.split()[1].compact_sizes(chunk, total)

  def bytes_per_state(self, dtype: Any, k: int, kernel: bool = False) -> int:
    """Deprecated alias of :meth:`capjax.Execution.bytes_per_state` (with this config's flywheel)."""
    return self.split()[1].bytes_per_state(dtype, k, kernel, self.flywheel)

  def chunk(self, dtype: Any = None, k: Optional[int] = None, backend: Optional[str] = None) -> int:
    """Deprecated alias of :meth:`capjax.Execution.chunk` (with this config's aliases and flywheel)."""
    return self.split()[1].chunk(dtype, k, backend, self.flywheel)


class PolygonStatus(enum.IntEnum):
  """How a :class:`Polygon` was obtained (``Polygon.status``)."""

  #: Complete: a convex hull, or a support polygon whose inner and outer
  #: approximations are within the requested tolerance (``Polygon.gap``).
  OK = 0
  #: The vertex capacity ran out first; ``gap`` says how far from converged.
  CAPACITY = 1
  #: The region is empty (no static equilibrium anywhere), or there is no
  #: active contact: no vertex.
  EMPTY = 2
  #: The region is unbounded in some direction within the search radius; the
  #: vertices span only the directions where it is bounded (an inner
  #: approximation).
  UNBOUNDED = 3
  #: An LP hit its pivot cap (``Config.max_iterations``); vertices so far kept.
  LP_FAILED = 4


@_pytree
class Polygon:
  """A convex polygon in the ground plane, with a fixed vertex capacity ``V``.

  Attributes:
    vertices: ``(..., V, 2)`` world ``(x, y)`` [m], counter-clockwise; only the
      first ``count`` are meaningful (the rest repeat the last one).
    mask: ``(..., V)`` bool, ``True`` for the first ``count`` slots.
    count: ``(...)`` int32 number of vertices (1: a point, 2: a segment).
    gap: ``(...)`` [m] bound on the distance from any point of the true region
      to this polygon (0 for a convex hull): the largest distance between an
      edge and the outer approximation built from the supporting lines.
    status: ``(...)`` int32, a :class:`PolygonStatus` value.
  """

  vertices: jax.Array
  mask: jax.Array
  count: jax.Array
  gap: jax.Array
  status: jax.Array
