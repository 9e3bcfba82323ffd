"""Labelling over several devices: :func:`capjax.capturability` sharded with ``jax.sharding``.

:func:`label_sharded` takes what :func:`capjax.capturability` takes and returns
the same :class:`Result`, computed on every device of a one-axis
``jax.sharding.Mesh`` (default: all local devices). The batch is flattened on
the host and cut into calls; in each call every device judges its own slice
with the one-device engine (``jax.shard_map``: no communication between
devices, each stops at its own slowest state), and the results come back to
the host in the caller's order. A call has at most ``chunk_size`` states per
device (rounded up to whole engine chunks), so device memory stays bounded
however large the batch is.

**Why the split follows the engine's chunks.** The engine judges a flat batch
in one solve (at most ``execution.chunk(dtype, K)`` states: 1,024 on CPU, up to
2**20 on accelerators) or in a ``lax.map`` over chunks of that size, and XLA compiles
each solve for its shape: the same state judged in a 75-state and in a
256-state solve, or in a chunk solved inside and outside the loop, rounds
differently (about 1e-13 on margins, and now and then a degenerate pivot more
or less). So every device here runs what the one-device call runs: whole
chunks of its grid, the same states with the same padding (copies of the last
state), at least two chunks per device (the loop); a batch of one chunk runs
on one device. The results are then bitwise identical to
``capturability(..., config=config)`` on the same backend. The price: a
device gets at least two chunks, padding where the batch has fewer, so a
batch spreads over the devices only from ``2 x devices`` chunks on; lower
``Execution.chunk_size`` to spread smaller batches (and pass the same one to
the one-device call to compare).

:func:`label_rollout_sharded` does the same for
:func:`capjax.mjx.rollout.label_rollout`: the engine and the capture-point
baselines, the costly parts, run sharded over the recorded states (environment
after environment), and ``label_rollout`` itself, given their results, finds the
outcomes and lead times.

**Several processes** (``jax.distributed``): both functions use the devices of
the calling process only, each process labelling the states it was given; a
mesh that holds another process's devices is an error. See
``docs/benchmarks.md`` ("Multi-device labelling") for a multi-host run.
"""

from __future__ import annotations

import functools
import math
from typing import Callable, Optional

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from capjax._progress import Progress
from capjax.batching import map_chunked
from capjax.capturability import _checked, capturability
from capjax.execution import Execution
from capjax.types import CentroidalState, Config, Contacts, Result


def default_mesh(axis: str = "batch") -> Mesh:
  """A one-axis mesh named ``axis`` over the devices of this process (``jax.local_devices()``)."""
  devices = jax.local_devices()
  return jax.make_mesh((len(devices),), (axis,), devices=devices)


def _check_mesh(mesh: Optional[Mesh]) -> Mesh:
  mesh = default_mesh() if mesh is None else mesh
  if len(mesh.axis_names) != 1:
    raise ValueError(f"the mesh must have one axis (the batch), got axes {mesh.axis_names}")
  me = jax.process_index()
  others = sorted({d.process_index for d in mesh.devices.flat} - {me})
  if others:
    # Host arrays go in and come back per call: only this process's devices can take them.
    raise ValueError(f"the mesh holds devices of processes {others}, but sharded labelling uses the devices of "
                     f"the calling process (process {me}) only; under jax.distributed give each process its own "
                     "slice of the batch and a mesh of jax.local_devices() (the default)")
  return mesh


@functools.lru_cache(maxsize=None)
def _program(fn: Callable, mesh: Mesh, static: tuple) -> Callable:
  """``fn(batch, shared, **static)`` jitted over the mesh: each device its slice of ``batch``, no communication."""
  spec = PartitionSpec(mesh.axis_names[0])
  # check_vma=False: the engine's while-loop carries start as constants that each
  # device's states then change; there is no collective for the check to guard.
  body = jax.shard_map(functools.partial(fn, **dict(static)), mesh=mesh, in_specs=(spec, PartitionSpec()),
                       out_specs=spec, check_vma=False)
  return jax.jit(body)


def map_sharded(fn: Callable, batch, shared=None, *, engine_chunk: int, mesh: Optional[Mesh] = None,
                chunk_size: Optional[int] = None, progress: bool | Progress = False, label: str = "states",
                on_chunk: Optional[Callable[[int, int, float], None]] = None, **static):
  """``fn(batch, shared, **static)`` of a flat host batch, on the devices of ``mesh``, call by call.

  ``fn`` is a per-state map that judges its batch in one solve or in chunks of
  ``engine_chunk`` states (as :func:`capjax.capturability` does with
  ``execution.chunk(dtype, K)``); every device gets whole chunks of the one-device grid,
  at least two, so the outputs equal one-device ``fn(batch, shared)`` bitwise
  (see the module docstring).

  Args:
    fn: maps a pytree of arrays with leading dim ``B``, ``shared`` and
      ``static`` to a pytree of arrays with leading dim ``B``. A module-level
      function: the compiled program is cached on ``(fn, mesh, static)``.
    batch: pytree of host arrays sharing the leading dim ``N``.
    shared: pytree of arrays every device gets whole (or ``None``).
    engine_chunk: ``fn``'s own chunk size.
    mesh: a one-axis mesh of this process's devices (default :func:`default_mesh`).
    chunk_size: states per device per call, rounded up to whole chunks, two
      at least (default: the whole batch in one call).
    progress: ``True`` or a :class:`capjax._progress.Progress` to advance.
    on_chunk: called as ``on_chunk(start, n_real, seconds)`` after each call (as in
      :func:`capjax.batching.map_chunked`).
    label: the progress bar's title.
    static: hashable keyword arguments of ``fn`` (e.g. ``config``).

  Returns:
    ``fn``'s output pytree of NumPy arrays with leading dim ``N``, in order.
  """
  mesh = _check_mesh(mesh)
  if chunk_size is not None and chunk_size < 1:
    raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
  leaves, tree = jax.tree_util.tree_flatten(batch)
  leaves = [np.asarray(x) for x in leaves]
  n = len(leaves[0])
  if n == 0:
    out = jax.eval_shape(functools.partial(fn, **static), jax.tree_util.tree_unflatten(tree, leaves), shared)
    return jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), out)
  # The one-device call's grid: one solve of all n states, or a lax.map over chunks of
  # engine_chunk. Each device must run the same: whole chunks, and at least two of them, as a
  # chunk solved outside the loop may compile (and round) differently from one inside it.
  unit = n if n <= engine_chunk else engine_chunk
  units = -(-n // unit)
  per_device = 1 if units == 1 else max(2, -(-units // mesh.size))
  if chunk_size is not None and units > 1:
    per_device = max(2, min(per_device, -(-chunk_size // unit)))
  n_dev = 1 if units == 1 else mesh.size
  size = n_dev * per_device * unit  # states per call
  if n_dev == 1:
    # Nothing to split: fn itself on the mesh's first device. On the default device the
    # host arrays go in as they are: committed ones would miss fn's compilation cache.
    device = mesh.devices.flat[0]
    default = device == jax.devices()[0] and jax.config.jax_default_device is None
    put = (lambda x: x) if default else functools.partial(jax.device_put, device=device)
    shared = put(shared)
    run = lambda x: fn(put(x), shared, **static)
  else:
    program = _program(fn, mesh, tuple(sorted(static.items())))
    split, whole = NamedSharding(mesh, PartitionSpec(mesh.axis_names[0])), NamedSharding(mesh, PartitionSpec())
    shared = jax.device_put(shared, whole)
    run = lambda x: program(jax.device_put(x, split), shared)
  out_tree = []

  def call(**arrays):
    x = [arrays[str(i)] for i in range(len(leaves))]
    m = len(x[0])
    if n_dev > 1 and m < size:
      # The only short call (a batch smaller than one call): pad it as map_chunked pads
      # the last one, with copies of the last state, so that every device gets whole chunks.
      x = [np.concatenate([v, np.repeat(v[-1:], size - m, axis=0)]) for v in x]
    ys, t = jax.tree_util.tree_flatten(run(jax.tree_util.tree_unflatten(tree, x)))
    out_tree[:] = [t]
    return {str(i): np.asarray(y)[:m] for i, y in enumerate(ys)}

  out = map_chunked(call, {str(i): v for i, v in enumerate(leaves)}, chunk_size=size, progress=progress, label=label,
                    on_chunk=on_chunk)
  return jax.tree_util.tree_unflatten(out_tree[0], [out[str(i)] for i in range(len(out))])


def _judge(batch: dict, gravity, config: Config, execution: Execution) -> Result:
  # gravity: one (3,) vector for every state (shared), or per state in the batch.
  gravity = batch["gravity"] if gravity is None else gravity
  return capturability(batch["com"], batch["com_vel"], batch["contacts"], batch.get("mass"), gravity, config=config,
                       execution=execution)


def label_sharded(com, com_vel=None, contacts: Optional[Contacts] = None, mass=None, gravity=(0.0, 0.0, -9.81), *,
                  mesh: Optional[Mesh] = None, chunk_size: Optional[int] = None, config: Config = Config(),
                  execution: Execution = Execution(), progress: bool | Progress = False,
                  on_chunk: Optional[Callable[[int, int, float], None]] = None) -> Result:
  """:func:`capjax.capturability` on the devices of a mesh, chunk by chunk.

  Args:
    com, com_vel, contacts, mass, gravity, config, execution: as for
      :func:`capjax.capturability` (``com`` may be a :class:`CentroidalState`),
      with any leading batch dims ``...`` that broadcast; the same checks
      raise the same errors.
    mesh: a one-axis ``jax.sharding.Mesh`` of this process's devices (default:
      all of them, :func:`default_mesh`).
    chunk_size: states per device per call, rounded up to whole engine chunks
      (``execution.chunk(dtype, K)``), two at least; bounds device memory. Default: the
      whole batch in one call.
    progress: ``True`` (a bar on stderr when it is a terminal) or a
      :class:`capjax._progress.Progress` to advance.
    on_chunk: called as ``on_chunk(start, n_real, seconds)`` after each call.

  Returns:
    A :class:`Result` of NumPy arrays with leading dims ``...``, bitwise equal
    to ``capturability(..., config=config, execution=execution)`` on the same backend. Each device
    gets whole engine chunks, two at least, so a batch of one chunk runs on
    one device and one of fewer than ``2 x devices`` chunks leaves some idle
    (see the module docstring). A host loop: not for use under ``jax.jit``.
  """
  if isinstance(com, CentroidalState):
    com, com_vel, contacts, mass = com.com, com.com_vel, com.contacts, com.mass
  host = lambda x: None if x is None else np.asarray(x)
  args = dict(com=host(com), com_vel=host(com_vel), mass=host(mass), gravity=host(gravity),
              contacts=None if contacts is None else jax.tree_util.tree_map(np.asarray, contacts))
  # capturability's own checks (shapes, dtypes, the host arrays' values) and batch shape,
  # without tracing the engine (as jax.eval_shape of capturability would, once more).
  config, execution = config.split(execution)
  _, batch, dtype = _checked(args["com"], args["com_vel"], args["contacts"], args["mass"], args["gravity"], config,
                             execution)
  n = math.prod(batch)
  # Broadcast views; reshape copies only an input broadcast along some of several batch dims.
  flat = lambda x, tail: np.broadcast_to(x, batch + tail).reshape((n,) + tail)
  c = args["contacts"]
  k = c.points.shape[-2]
  flat_batch = dict(com=flat(args["com"], (3,)), com_vel=flat(args["com_vel"], (3,)),
                    contacts=Contacts(points=flat(c.points, (k, 3)), normals=flat(c.normals, (k, 3)),
                                      mu=flat(c.mu, (k,)), mask=flat(c.mask, (k,)),
                                      tangents=None if c.tangents is None else flat(c.tangents, (k, 3))))
  if args["mass"] is not None:
    flat_batch["mass"] = flat(args["mass"], ())
  # One gravity vector stays one (as in capturability's own call, whose compilation the
  # one-device path then shares); per-state gravity is split with the states.
  gravity = args["gravity"]
  if gravity.ndim > 1:
    flat_batch["gravity"], gravity = flat(gravity, (3,)), None
  res = map_sharded(_judge, flat_batch, gravity, engine_chunk=execution.chunk(dtype, k, flywheel=config.flywheel),
                    mesh=mesh, chunk_size=chunk_size, progress=progress, label="capturability", on_chunk=on_chunk,
                    config=config, execution=execution)
  return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), res)


def _baseline_margins(state: CentroidalState, shared=None) -> dict:
  from capjax.mjx import rollout
  return rollout.baseline_margins(state)


def label_rollout_sharded(traj, *, mesh: Optional[Mesh] = None, chunk_size: Optional[int] = None,
                          progress: bool | Progress = False, baselines: str = "all", config: Config = Config(),
                          execution: Execution = Execution(),
                          result: Optional[Result] = None, cp_margin: Optional[dict] = None, **label_kwargs):
  """:func:`capjax.mjx.rollout.label_rollout` with the engine and the baselines sharded over a mesh.

  The ``(n, T)`` recorded states are judged as one flat batch, environment
  after environment (the order ``label_rollout`` flattens them in, so each
  device gets whole engine chunks of the one-device call): the engine by
  :func:`label_sharded`, the capture-point margins by :func:`map_sharded` of
  :func:`capjax.mjx.rollout.baseline_margins` (at every record, at record 0
  only or not at all, as ``baselines`` says). ``label_rollout`` then gets them
  as ``result`` and ``cp_margin`` for the outcomes and lead times, which cost
  little.

  Args:
    traj: a :class:`capjax.mjx.rollout.Trajectory`, leading dims ``(n, T)``.
    mesh, chunk_size, progress: as for :func:`label_sharded` (``chunk_size``
      counts recorded states).
    baselines, config, result, cp_margin, label_kwargs: as for ``label_rollout``
      (a given ``result`` or ``cp_margin`` is not computed again).
    execution: the engine's, as for :func:`label_sharded`.

  Returns:
    The :class:`capjax.mjx.rollout.Labels` of ``label_rollout(traj, ...)``,
    equal to it bitwise, as NumPy arrays.
  """
  from capjax.mjx import rollout
  if baselines not in rollout.BASELINE_MODES:
    raise ValueError(f"baselines must be one of {rollout.BASELINE_MODES}, got {baselines!r}")
  n, t = traj.slide.shape
  shard = dict(mesh=mesh, chunk_size=chunk_size, progress=progress)
  if result is None:
    result = label_sharded(traj.state, config=config, execution=execution, **shard)
  if cp_margin is None and baselines != "none":
    records = slice(None) if baselines == "all" else slice(0, 1)
    first = jax.tree_util.tree_map(lambda x: np.asarray(x)[:, records], traj.state)
    r = first.com.shape[1]
    flat = jax.tree_util.tree_map(lambda x: x.reshape((n * r,) + x.shape[2:]), first)
    # The baselines' support polygon chunks like the engine, with the default Config.
    m = map_sharded(_baseline_margins, flat, engine_chunk=Execution().chunk(), label="baselines", **shard)
    cp_margin = {}
    for region, v in m.items():
      # label_rollout's layout: nan where not computed (all records but 0 with "push").
      full = np.full((n, t), np.nan, v.dtype)
      full[:, records] = v.reshape(n, r)
      cp_margin[region] = full
  lab = rollout.label_rollout(traj, baselines=baselines, config=config, result=result, cp_margin=cp_margin,
                              **label_kwargs)
  return jax.tree_util.tree_map(np.asarray, lab)
