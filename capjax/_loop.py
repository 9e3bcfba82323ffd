"""The loop runtime: a masked per-state ``while`` over a batch, as an XLA loop or as one Pallas kernel.

Every stage of the engine is a loop of the
form ``while any(live(carry)): carry = step(carry, *args)`` over a batch of
states, in which a state that is done idles. :func:`masked_while` runs it in
one of two ways:

* **XLA loops** (``block=0``): one ``lax.while_loop`` over the batch. A vmapped
  loop costs every lane every iteration until its slowest state is done, and
  iteration counts have a long tail, so with ``compact`` the states still
  running are gathered into smaller batches as the loop goes on (tail
  compaction): the tail costs the lanes in it.
* **Kernels** (``block`` a power of two): the same loop inside a
  ``pallas_call``. An XLA loop keeps its carry in device memory, so each
  iteration reads and writes all of it; here each kernel instance loads
  ``block`` states, iterates on them on chip until all of its own are done, and
  writes them back once. On a GPU it lowers through Triton, which takes only
  power-of-two shapes and no gathers: every carried array is padded to
  power-of-two dimensions with zeros (the step must be built for that:
  ``simplex.Layout(width=...)``, whose reads are one-hot sums) and the batch
  to a multiple of ``block`` with copies of its last state; booleans travel as
  int32. Elsewhere it runs in Pallas's interpret mode (the kernel evaluated by
  XLA: the same results, slowly; for tests). The loop stops when no lane of the
  block runs, tested in the loop's condition (Triton's compiler crashed on that
  test carried from the body). A step skips the parts no state of its block
  needs with :func:`when`.

Every state takes the same steps either way; only which lanes compute them
changes. :func:`on_few` runs a rare stage on compact sub-batches of the states
that need it. Measurements behind these choices: ``docs/benchmarks.md``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl


def pow2(n: int) -> int:
  """The smallest power of two ``>= n``."""
  return 1 << max(0, (int(n) - 1).bit_length())


def _interpret() -> bool:
  """Whether kernels run in interpret mode when not told: off a GPU (tests patch this to lower for one)."""
  return jax.default_backend() != "gpu"


def when(pred, fn, default, *ops):
  """``fn(*ops)`` for a state where ``pred`` holds, skipped by a block of states where it holds for none.

  For the per-state bodies of kernel loops, which run vmapped over a block of
  states. Unbatched it is ``lax.cond(pred, fn, default, *ops)``; vmapped, one
  branch for the whole batch: ``fn`` (vmapped) if ``pred`` holds for any of
  its states, else ``default``. In a kernel that is a real branch (Triton's
  ``scf.if``, uniform across the instance's threads), so with one state per
  instance an iteration pays only for the steps its state takes (a pivot or
  an event, primal or dual pricing) instead of computing all and selecting.
  Where ``pred`` is False the result is ``fn``'s or ``default``'s: callers use
  it only where ``pred`` holds (or pass a ``default`` equal to ``fn`` there).

  Args:
    pred: bool scalar (per state).
    fn, default: ``f(*ops) -> pytree``, the same shapes and dtypes; ``default=None``: zeros.
    ops: arrays (pytrees) ``fn`` reads; ``fn`` may close over static values only.
  """
  if default is None:
    default = lambda *o: jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(fn, *o))

  @jax.custom_batching.custom_vmap
  def branch(pred, ops):
    return jax.lax.cond(pred, lambda o: fn(*o), lambda o: default(*o), ops)

  @branch.def_vmap
  def _batched(axis_size, in_batched, pred, ops):
    pred_b, ops_b = in_batched
    full = lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))
    ops = jax.tree_util.tree_map(full, ops, ops_b)
    anyp = jnp.max(full(pred, pred_b).astype(jnp.int32)) > 0  # (Triton reduces no booleans)
    out = jax.lax.cond(anyp, lambda o: jax.vmap(fn)(*o), lambda o: jax.vmap(default)(*o), ops)
    return out, jax.tree_util.tree_map(lambda _: True, out)

  return branch(pred, ops)


def masked(live, step):
  """``step`` taken only by the states where ``live(carry)`` holds; the others keep their carry.

  For a batch (or a kernel's block of several states) whose loop goes on while
  any state is live: ``step(carry, *args)`` is vmapped over the batch, and so
  is the result.
  """

  def stepped(c, *args):
    on = live(c)
    keep = jax.vmap(lambda o, a, b: jnp.where(o, a, b))
    return jax.tree_util.tree_map(lambda a, b: keep(on, a, b), step(c, *args), c)

  return stepped


def masked_while(live, step, carry, args=(), *, block: int = 0, compact: tuple = (), num_warps: int = 1,
                 interpret=None, name: str = "masked_while"):
  """``while any(live(carry)): carry = step(carry, *args)``, only the live states stepping.

  Args:
    live: ``live(carry) -> (B,)`` bool, the states whose loop goes on (a cap
      on the iterations belongs in it).
    step: ``step(carry, *args) -> carry``, one iteration (vmapped over the
      batch). Only the live states take it (:func:`masked`); a kernel
      instance of one state steps only while that state is live, so it runs
      ``step`` unmasked. For kernels it is written for the padded shapes (see
      the module docstring): the padding starts as zeros, and the step must
      leave it inert (as the simplex's pivots leave zero columns zero) or
      never read it.
    carry: a pytree of ``(B, ...)`` arrays.
    args: a pytree of ``(B, ...)`` arrays passed to ``step``, not carried.
    block: 0: an XLA loop; a power of two: one Pallas kernel of ``block``
      states per instance.
    compact: XLA loops only: decreasing sub-batch sizes of the tail (see the
      module docstring); ``()``: none.
    num_warps: Triton warps per kernel instance.
    interpret: Pallas's interpret mode; ``None``: when the default backend is not a GPU.
    name: the kernel's name (in profiles and the compiled program).

  Returns:
    The final carry, with the input's shapes and dtypes.
  """
  if block == 0:
    return _xla_while(live, step, carry, args, compact)
  if block < 1 or block & (block - 1):
    raise ValueError(f"block must be 0 or a power of two, got {block}")
  return _kernel_while(live, step, carry, args, block, num_warps, interpret, name)


def _xla_while(live, step, carry, args, compact):
  """:func:`masked_while` as ``lax.while_loop``, its tail gathered into the sizes of ``compact`` in turn.

  Once no more than ``compact[0]`` states still run, they are gathered (with
  their ``args``) into a batch of that size, the loop goes on there (and so on
  down the sizes), and the results are scattered back.
  """
  stepped = masked(live, step)

  def loop(c, until):
    return jax.lax.while_loop(lambda c: jnp.sum(live(c)) > until, lambda c: stepped(c, *args), c)

  B = live(carry).shape[0]
  sizes = [k for k in compact if k < B]
  if not sizes:
    return loop(carry, 0)
  c = loop(carry, sizes[0])
  # Padding slots copy the last state; they compute a lane's steps twice and are dropped.
  idx = jnp.nonzero(live(c), size=sizes[0], fill_value=B)[0]
  g = jnp.minimum(idx, B - 1)
  sub, sub_args = jax.tree_util.tree_map(lambda x: x[g], (c, args))
  sub = _xla_while(live, step, sub, sub_args, sizes[1:])
  return jax.tree_util.tree_map(lambda x, y: x.at[idx].set(y, mode="drop"), c, sub)


def _padded_shape(shape, Bp):
  return (Bp,) + tuple(pow2(d) for d in shape[1:])


def _pad(x, Bp):
  """``x`` ``(B, ...)`` padded to ``_padded_shape``: copies of the last state, then zeros; bool as int32."""
  x = jnp.asarray(x)
  if x.dtype == jnp.bool_:
    x = x.astype(jnp.int32)
  B = x.shape[0]
  x = jnp.concatenate([x, jnp.broadcast_to(x[-1:], (Bp - B,) + x.shape[1:])]) if Bp > B else x
  return jnp.pad(x, [(0, 0)] + [(0, pow2(d) - d) for d in x.shape[1:]])


def _kernel_while(live, step, carry, args, block, num_warps, interpret, name):
  """:func:`masked_while` as one ``pallas_call``: each block of states loops until its own are done."""
  if block < 1 or block & (block - 1):
    raise ValueError(f"block must be a power of two, got {block}")
  if interpret is None:
    interpret = _interpret()
  if block > 1:
    step = masked(live, step)
  c_leaves, c_def = jax.tree_util.tree_flatten(carry)
  a_leaves, a_def = jax.tree_util.tree_flatten(args)
  leaves = [jnp.asarray(x) for x in c_leaves + a_leaves]
  B = leaves[0].shape[0]
  Bp = -(-B // block) * block
  n_c = len(c_leaves)
  shapes = [_padded_shape(x.shape, Bp) for x in leaves]

  def kernel(*refs):
    ins, outs = refs[:len(leaves)], refs[len(leaves):]
    vals = [r[...] != 0 if x.dtype == jnp.bool_ else r[...] for r, x in zip(ins, leaves)]
    c = jax.tree_util.tree_unflatten(c_def, vals[:n_c])
    a = jax.tree_util.tree_unflatten(a_def, vals[n_c:])
    c = jax.lax.while_loop(lambda c: jnp.max(live(c).astype(jnp.int32)) > 0, lambda c: step(c, *a), c)
    for r, x in zip(outs, jax.tree_util.tree_leaves(c)):
      r[...] = x.astype(r.dtype)

  spec = lambda s: pl.BlockSpec((block,) + s[1:], lambda i, n=len(s): (i,) + (0,) * (n - 1))
  out_dt = lambda x: jnp.int32 if x.dtype == jnp.bool_ else x.dtype
  params = {}
  if not interpret:
    from jax.experimental.pallas import triton as pl_triton
    params = dict(compiler_params=pl_triton.CompilerParams(num_warps=num_warps))
  out = pl.pallas_call(
      kernel,
      out_shape=[jax.ShapeDtypeStruct(s, out_dt(x)) for s, x in zip(shapes[:n_c], leaves[:n_c])],
      grid=(Bp // block,),
      in_specs=[spec(s) for s in shapes],
      out_specs=[spec(s) for s in shapes[:n_c]],
      interpret=interpret,
      name=name,
      **params,
  )(*[_pad(x, Bp) for x in leaves])
  crop = lambda y, x: y[tuple(slice(0, d) for d in x.shape)].astype(x.dtype)
  return jax.tree_util.tree_unflatten(c_def, [crop(y, x) for y, x in zip(out, leaves[:n_c])])


def on_few(mask, fn, inputs, empty, size=None):
  """``fn(inputs, alive)`` for the states where ``mask`` holds, run on compact sub-batches.

  A rare stage would otherwise run a whole loop over every lane of a chunk for
  the sake of one or two. The states in ``mask`` are gathered, in order, into
  groups of ``size`` (default: ``max(8, B // 16)``); ``fn`` runs on each group
  that holds any (a ``scan`` over the groups, each step a ``lax.cond``), and
  its per-state outputs are scattered back; states outside ``mask`` keep their
  entry of ``empty``, a whole batch's output of ``fn``'s structure (built by
  the caller: ``jax.eval_shape(fn, ...)`` would trace ``fn``'s loops a second
  time).

  One ``fn`` serves every count of such states, so its loops are compiled
  once (a second branch for the whole batch would double this stage's share
  of the compile time); a chunk where many states need the stage runs their
  groups one after the other.

  Args:
    mask: ``(B,)`` bool; fn: ``fn(inputs, alive) -> pytree of (b, ...)``;
    inputs: pytree of ``(B, ...)``; empty: pytree of ``(B, ...)``.
  """
  B = mask.shape[0]
  size = size or max(8, B // 16)
  if size >= B:
    return fn(inputs, mask)
  n_groups = -(-B // size)
  # The states of mask first (in order), then B: padding, dropped by the scatter.
  order = jnp.nonzero(mask, size=n_groups * size, fill_value=B)[0]
  count = jnp.sum(mask)

  def group(out, g):
    def run(out):
      idx = jax.lax.dynamic_slice(order, (g * size,), (size,))
      sub = jax.tree_util.tree_map(lambda x: x[jnp.minimum(idx, B - 1)], inputs)
      res = fn(sub, idx < B)
      return jax.tree_util.tree_map(lambda z, o: z.at[idx].set(o, mode="drop"), out, res)

    return jax.lax.cond(g * size < count, run, lambda out: out, out), None

  out, _ = jax.lax.scan(group, empty, jnp.arange(n_groups))
  return out
