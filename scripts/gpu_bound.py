"""Upper bounds on capjax's GPU throughput from the problem's own sizes (issue 7's "memory-bandwidth limit").

    python scripts/gpu_bound.py [--states 2000] [--contacts 2 3 4]

Runs the engine on a pool of random stances (on whatever device JAX uses; the
counts hardly depend on it) for the pivots and pieces each state takes, and
prints, per contact count and dtype, the states/s that a GPU of a given memory
bandwidth and arithmetic peak could reach at best under two models:

* ``I/O``: every state's inputs are read once and its ``Result`` written once;
  nothing else touches memory. The bound of a kernel that keeps each state's
  tableau in registers or shared memory for its whole run.
* ``carry``: as ``I/O``, plus one read and one write of the state's tableau
  per loop iteration (pivot or piece). This is what a loop whose state lives
  in device memory between iterations pays at least (XLA's ``while_loop`` on a
  GPU: each iteration's kernels read the carry from memory and write it back),
  and it is a lower bound on that traffic: XLA's several kernels per iteration
  each read the tableau.

Each is also bounded by arithmetic: the rank-one update of a pivot alone is
``2 x rows x cols`` flops per iteration. Two iteration counts are shown: the
pool's mean (every lane busy to the end) and its maximum (a lockstep batch
with no compaction, where every lane waits for the slowest state).

The cards' peaks are the vendors' data-sheet figures (``CARDS`` below);
nothing here is measured on a GPU. Compare with the GPU rows of
``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import capjax  # noqa: E402
from capjax import scenarios, simplex  # noqa: E402

# name: (memory bandwidth [B/s], float32 peak [flop/s], float64 peak [flop/s]), data-sheet figures
# (non-tensor-core peaks; the engine does no matrix products the tensor cores could take).
CARDS = {
  "H100 SXM": (3.35e12, 67e12, 34e12),
  "H200": (4.8e12, 67e12, 34e12),
}


def counts(n_contacts: int, n: int, seed: int):
  """(points per state, mean and max loop iterations per state, input and output bytes per state at float64)."""
  pool = scenarios.random_multi_contact(jax.random.PRNGKey(seed), n, n_contacts)
  r = jax.block_until_ready(capjax.capturability(pool))
  iters = np.asarray(r.n_pivots) + np.asarray(r.n_pieces)
  inputs = (pool.com, pool.com_vel, pool.contacts.points, pool.contacts.normals, pool.contacts.mu,
            pool.contacts.mask, pool.mass)
  in_bytes = sum(np.asarray(x).nbytes for x in inputs) / n
  out_bytes = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(r)) / n
  return pool.contacts.points.shape[-2], float(iters.mean()), int(iters.max()), in_bytes, out_bytes


def bounds(points: int, iterations: float, in_bytes: float, out_bytes: float, itemsize: int,
           bandwidth: float, flops: float):
  """(I/O bound, carry bound) [states/s] for one state of ``iterations`` loop iterations."""
  layout = simplex.Layout(n_lam=4 * points)  # 4 friction-cone generators per contact point
  rows, cols = layout.n_rows + 2, layout.n_cols
  tableau = rows * cols * itemsize
  io = (in_bytes + out_bytes) * itemsize / 8  # the pool is float64; bools and int32 are few
  work = iterations * 2 * rows * cols
  return (min(bandwidth / io, flops / work),
          min(bandwidth / (io + 2 * tableau * iterations), flops / work)), (rows, cols, tableau, io)


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--states", type=int, default=2000)
  p.add_argument("--contacts", type=int, nargs="+", default=[2, 3, 4])
  p.add_argument("--seed", type=int, default=0)
  args = p.parse_args()
  print(f"counts from {args.states} random stances per setting on {jax.devices()[0].device_kind}, float64\n")
  print("| contacts | dtype | tableau | bytes/iteration (r+w) | I/O bytes/state | iterations mean / max | card "
        "| I/O bound [states/s] | carry bound, mean [states/s] | carry bound, max [states/s] |")
  print("| --- | --- | --- | ---: | ---: | ---: | --- | ---: | ---: | ---: |")
  for k in args.contacts:
    points, mean, mx, in_b, out_b = counts(k, args.states, args.seed)
    for dtype, itemsize in (("float32", 4), ("float64", 8)):
      for card, (bw, f32, f64) in CARDS.items():
        flops = f32 if itemsize == 4 else f64
        (io_b, carry_mean), (rows, cols, tab, io) = bounds(points, mean, in_b, out_b, itemsize, bw, flops)
        _, carry_max = bounds(points, mx, in_b, out_b, itemsize, bw, flops)[0]
        print(f"| {k} | {dtype} | {rows} x {cols} | {2 * tab:,} | {io:,.0f} | {mean:.1f} / {mx} | {card} "
              f"| {io_b:.2e} | {carry_mean:.2e} | {carry_max:.2e} |")


if __name__ == "__main__":
  main()
