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

from capjax import _cpu_flags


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
  #: The input was not finite, had mu <= 0, a zero normal, mass <= 0, a zero
  #: gravity or no active contact.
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
      MAX_ITERATIONS and INVALID_INPUT.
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


#: Calls of at least this many states get tail compaction by default (``Config.compact``), on CPU and on
#: accelerators: where it was measured to repay its extra compilation within a few calls (CPU, batch 1e5),
#: and where the calls are large enough to be worth it (GPU, measured at 1e6 only).
_AUTO_COMPACT_FROM = {"cpu": 4096, "accelerator": 1 << 18}

#: Device bytes per state of a compiled chunk (its arguments, outputs and temporaries) as
#: ``itemsize * (a * K + b) + c``, for (no flywheel, flywheel): XLA's buffer assignment of the
#: forward program, ``scripts/memory.py`` on the CPU, fitted to K = 4-16 in float32 and float64
#: (exact to 0.3%; docs/benchmarks.md item 20; refitted in item 27, to 0.11%). Independent of
#: ``max_pieces`` there: the recorded bases are dead in a forward call, and XLA drops them; a
#: derivative's program holds more.
_BYTES_PER_STATE = {False: (134, 282, 212), True: (178, 706, 181)}
#: A chunk's states on an accelerator take at most this many bytes (with the batch's own inputs and
#: outputs, a batch of 1e6 states then fits in 8 GB).
_ACCELERATOR_CHUNK_BYTES = 7e9


@dataclasses.dataclass(frozen=True)
class Config:
  """Static settings of the engine (hashable: a jit static argument).

  Attributes:
    max_iterations: cap on each stage's loop (walk, static interval, walk
      back, margin): each iteration is one simplex pivot or one integrated
      linear piece. A state that needs more ends with ``Status.MAX_ITERATIONS``.
    max_reversals: restarts with the velocity reversed allowed for C3.3
      (each one a walk of its own); 0 reports every C3.3 as such.
    max_pieces: cap on the linear pieces of ddalpha_min one walk may
      integrate (their bases are kept for the derivatives). More also gives
      ``Status.MAX_ITERATIONS``.
    zero_velocity_tol: speeds at or below this [m/s] count as zero velocity.
    feasibility_tol: primal / dual feasibility tolerance of the simplex,
      relative to the problem scale (|g|). ``None``: 1e-9 in float64, 1e-5 in
      float32.
    max_margin: the margin reported for unbounded deceleration [m/s^2].
    max_alpha: stands for an unbounded end of a linear piece or of the static
      interval [m].
    bland_after: consecutive degenerate pivots after which the pivot rule
      switches from Dantzig's to Bland's (anti-cycling).
    chunk_size: states per sequential chunk of a large batch. ``None``: on CPU
      64 where XLA compiles each of the engine's loops as one function
      (:func:`capjax.configure_cpu` asks for it: the chunk's data then stay in
      the core's L2 cache, 1.2-1.7x the states/s of chunks of 1,024 over the
      2-core CPU's cores, ``docs/benchmarks.md`` item 30), else 1,024 (the loops'
      per-iteration overhead spread over enough lanes while their data stays in
      cache: 1.04-1.33x less CPU time per state than 256 at batches of 1e3-1e5
      on the 2-core CPU, item 18); and
      on accelerators (which want wide batches) the largest power of two up to
      2**20 whose states take at most 7 GB (:meth:`bytes_per_state`): for two
      feet (8 points) 2**19 in float32 and 2**18 in float64 (twice that with
      XLA loops, whose states take half the memory of the kernels',
      ``kernel_block``), fewer with more points or a flywheel.
    angular_momentum_rate_max: beyond the paper: a bound [N m] on each
      component of the rate of change of the centroidal angular momentum
      while the CoM decelerates (a flywheel, the extension the paper's
      Sec. V-D and VI call for). 0 (default) is the paper's model, constant
      angular momentum. The bound enters each LP (25) as 8 columns, the
      vertices of the box of rates, and a 7th row that makes their weights a
      convex combination; the static interval keeps the paper's LP, since a
      flywheel cannot hold a torque at rest forever. Needs ``mass``.
    compact: tail compaction of the loops, a factor ``k`` (0: off). A vmapped
      loop runs every lane until the chunk's slowest state is done, and
      iteration counts have a long tail (the most pivots are about 3x the mean
      on random stances). With ``k``, once at most ``chunk / k`` states still
      run a stage's loop they are gathered into a batch of that size, and
      (``compact_levels``) again at ``chunk / k**2`` (sizes of at least 8
      states), so the tail costs the lanes in it. Results are bitwise the
      same. Each loop body is compiled once per size, so compilation takes
      longer: on the 2-core CPU, ``k = 4`` gave 1.4-2x the states/s at batch
      1e5 for 3-9 s more compilation; on one H100 at batch 1e6, 3.0x in float32 and 1.8x in
      float64 for 8-9 s more (``docs/benchmarks.md``). ``None`` (default): 4
      for calls of at least 4,096 states on CPU (where the time saved repays
      the compilation within a few calls) and of at least 2**18 states on
      accelerators (measured at 1e6 only; a one-off call there pays more in
      compilation than it saves: pass 0), else off.
    compact_levels: how many times ``compact`` gathers a loop's tail: 1 (at
      ``chunk / k``) or 2 (also at ``chunk / k**2``). ``None`` (default): 1 on
      the CPU, where the second gather saved no time (chunks of 1,024, 2-4
      contacts: median CPU time per call 0.97-1.06x that of one level) and
      cost 2-14 s of a first call's tracing and compilation at batch 1e5
      (four more loops); 2 on accelerators (measured with two levels only;
      ``docs/benchmarks.md`` item 25).
    kernel_block: 0: each stage's loop is an XLA ``while_loop`` over the
      chunk. A power of two ``k``: each loop runs as one Pallas kernel in
      which every ``k`` states iterate on chip until those ``k`` are done
      (no tail to compact; ``compact`` is then unused). The same steps and
      results as the XLA loops, up to rounding (the kernel's reads are
      one-hot sums; 1e6 states on an H100 and on an H200: bitwise equal in
      both dtypes, ``docs/benchmarks.md`` item 28). Made for GPUs (Triton);
      elsewhere it runs in Pallas's interpret mode, which is slow (for
      tests). Not with a flywheel (its 7 rows, a 9-row tableau, have no
      power-of-two shape): such states use XLA loops. ``None`` (default): 1
      on a GPU (at batch 1e6, two feet: 5.6x the XLA loops' states/s in
      float32 and 4.0x in float64 on one H100, 4.5x and 3.3x on one H200),
      else 0; ``docs/benchmarks.md`` items 23-24, 27-28. Like the chunk, it
      follows JAX's default backend when the engine is traced: a call placed
      on the CPU while a GPU is the default backend needs ``kernel_block=0``.
    kernel_warps: Triton warps per kernel instance (1 was the fastest of 1-4).

  The defaults are the ones tests and benchmarks use.
  """

  max_iterations: int = 120
  max_pieces: int = 24
  max_reversals: int = 2
  zero_velocity_tol: float = 1e-9
  feasibility_tol: Optional[float] = None
  max_margin: float = 1e3
  max_alpha: float = 1e6
  bland_after: int = 4
  chunk_size: Optional[int] = None
  angular_momentum_rate_max: float = 0.0
  compact: Optional[int] = None
  compact_levels: Optional[int] = None
  kernel_block: Optional[int] = None
  kernel_warps: int = 1

  def kernel(self, dtype: Any, backend: Optional[str] = None) -> int:
    """The ``kernel_block`` in force for states in ``dtype`` (0: XLA loops); ``backend`` as for :meth:`chunk`.

    The default is the same for float32 and float64 (each measured on its own,
    ``docs/benchmarks.md`` item 24); ``dtype`` stays so that callers need not know.
    """
    del dtype
    if self.angular_momentum_rate_max > 0:
      return 0
    if self.kernel_block is not None:
      return self.kernel_block
    return 1 if (backend or jax.default_backend()) == "gpu" else 0

  def compact_sizes(self, chunk: int, total: Optional[int] = None) -> tuple:
    """Sub-batch sizes for the loops' tails in a chunk of ``chunk`` states (of ``total`` in the call)."""
    cpu = jax.default_backend() == "cpu"
    k = self.compact
    if k is None:  # auto (docs/benchmarks.md)
      k = 4 if (total or chunk) >= _AUTO_COMPACT_FROM["cpu" if cpu else "accelerator"] else 0
    levels = self.compact_levels or (1 if cpu else 2)
    return tuple(chunk // k ** i for i in range(1, levels + 1) if k >= 2 and chunk // k ** i >= 8)

  def bytes_per_state(self, dtype: Any, k: int, kernel: bool = False) -> int:
    """Device memory [bytes] per state of a forward call with ``k`` contact points, in ``dtype``.

    The compiled chunk's arguments, outputs and temporaries (the tableaux of the
    states in flight), as XLA's buffer assignment gives them (measured on the
    CPU, ``scripts/memory.py``); a batch of ``n`` states in chunks of ``m``
    needs about ``m * bytes_per_state`` plus its own inputs and outputs.
    ``kernel``: the loops run as kernels (:meth:`kernel`): twice that, the
    measure of item 23's kernels, which held padded copies of the carry (on an
    H200: 11,265 B per float32 state of two feet against 5,706 with XLA loops;
    ``docs/benchmarks.md`` item 23). Since item 27 they hold none, and 1e6
    float32 states in chunks of 2**19 took 5,026 B per state there, so this is
    a loose bound, kept because the chunk sizes it gives were measured.
    """
    a, b, c = _BYTES_PER_STATE[self.angular_momentum_rate_max > 0]
    return (2 if kernel else 1) * (jnp.dtype(dtype).itemsize * (a * k + b) + c)

  def chunk(self, dtype: Any = None, k: Optional[int] = None, backend: Optional[str] = None) -> int:
    """The chunk size in force for states in ``dtype`` with ``k`` contact points.

    Without ``dtype`` and ``k`` (programs other than the engine's): 2**20 on
    accelerators. ``backend``: ``"cpu"``, ``"gpu"``, ... (default: JAX's
    default backend).
    """
    if self.chunk_size is not None:
      return self.chunk_size
    if (backend or jax.default_backend()) == "cpu":
      return 64 if _cpu_flags.small_loops() else 1024
    chunk = 1 << 20
    if dtype is not None and k is not None:
      size = self.bytes_per_state(dtype, k, self.kernel(dtype, backend) > 0)
      while chunk > 1024 and chunk * size > _ACCELERATOR_CHUNK_BYTES:
        chunk //= 2
    return chunk

  def tol(self, dtype: Any) -> float:
    if self.feasibility_tol is not None:
      return self.feasibility_tol
    return 1e-9 if jnp.dtype(dtype) == jnp.float64 else 1e-5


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
