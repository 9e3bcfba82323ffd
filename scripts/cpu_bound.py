"""How close the engine is to a bare pivot loop on this machine's CPU (issue 7's CPU goal).

    python scripts/cpu_bound.py [--batch 100000] [--contacts 2] [--chunk 1024]
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python scripts/cpu_bound.py   # both cores

Measures, in float64 on the CPU, in one run:

* the engine: ``capjax.capturability`` on ``--batch`` random stances (a pool
  of 2,000 tiled), chunks of ``--chunk`` states with tail compaction k = 4, one
  device; its states/s and the loop iterations (pivots + pieces) per state;
* a bare loop: the same number of batched Gauss-Jordan pivots per state (the
  engine's mean iteration count, rounded up) on tableaux of the engine's size,
  chunk by chunk, with nothing around it but the choice of pivot (largest
  reduced-cost entry, then largest entry of that column): what any XLA loop
  program that pivots once per iteration pays at least. On several host
  devices it also runs sharded over all of them (``jax.pmap``).

The bare loop's states/s over all devices is an upper bound on an XLA
``while_loop`` engine with the engine's iteration counts on this machine; the
ratio engine / bare says how much of each iteration is the rest of the
algorithm (ratio tests, statuses, bookkeeping) rather than the pivot itself.
The calls per loop body (fusions, copies and other thunks of the compiled
program's ``while`` bodies, counted as ``scripts/profile_latency.py`` does)
show where that goes: XLA's CPU runtime runs each call as one pass over the
chunk's lanes.
"""

from __future__ import annotations

import argparse
import math
import os

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import capjax  # noqa: E402
from capjax import scenarios, simplex  # noqa: E402
# scripts/ is on sys.path when run as a script
from gpu_costs import best_of  # noqa: E402
from gpu_quick import tiled  # noqa: E402
from profile_latency import loop_bodies  # noqa: E402


def bare_pivots(T, n_pivots: int):
  """``n_pivots`` Gauss-Jordan pivots of one ``(rows, cols)`` tableau ``T``, each chosen from the data.

  The entering column is the largest entry of the last row (the engine's
  phase-2 reduced costs live there), the leaving row the largest entry of
  that column among the equality rows: partial pivoting keeps the random
  tableau's entries bounded over the loop.
  """
  rows, cols = T.shape
  n_eq = rows - 2

  def body(_, T):
    j = jnp.argmax(jnp.abs(T[rows - 1, :cols - 3]))
    col = T[:, j]
    r = jnp.argmax(jnp.where(jnp.arange(rows) < n_eq, jnp.abs(col), -1.0))
    prow = T[r, :]
    er = (jnp.arange(rows) == r).astype(T.dtype)
    return T - jnp.outer(col - er, prow / col[r])

  return jax.lax.fori_loop(0, n_pivots, body, T)


def bare_loop(tableaux, n_pivots: int, chunk: int):
  """The bare loop over a ``(batch, rows, cols)`` stack, ``chunk`` tableaux per vmapped step (as the engine's chunks)."""
  b, rows, cols = tableaux.shape
  chunks = tableaux.reshape(b // chunk, chunk, rows, cols)
  return jax.lax.map(jax.vmap(lambda T: bare_pivots(T, n_pivots)), chunks).reshape(b, rows, cols)


def tableau_shape(points: int):
  """The engine's tableau ``(rows, cols)`` for ``points`` contact points (4 generators each)."""
  layout = simplex.Layout(n_lam=4 * points)
  return layout.n_rows + 2, layout.n_cols


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--batch", type=int, default=100_000)
  p.add_argument("--contacts", type=int, nargs="+", default=[2])
  p.add_argument("--chunk", type=int, default=1024)
  p.add_argument("--pool", type=int, default=2000)
  p.add_argument("--repeats", type=int, default=3)
  args = p.parse_args()
  n_dev = jax.local_device_count()
  batch = args.chunk * math.ceil(args.batch / (args.chunk * n_dev)) * n_dev  # whole chunks on every device
  print(f"{os.cpu_count()} CPUs, {n_dev} host device(s), jax {jax.__version__}, float64, batch {batch:,}, "
        f"chunks of {args.chunk}\n")
  print("| contacts | tableau | engine iterations mean / max | engine [states/s], 1 device | bare pivots "
        "per state | bare [states/s], 1 device | engine / bare | bare [states/s], "
        f"{n_dev} device(s) | calls per loop body: bare; engine's loops, sorted |")
  print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
  config = capjax.Config(chunk_size=args.chunk, compact=4)
  for k in args.contacts:
    pool = scenarios.random_multi_contact(jax.random.PRNGKey(0), args.pool, k)
    states = tiled(pool, batch, jnp.float64)
    run = jax.jit(lambda s: capjax.capturability(*s, config=config))
    t_engine = best_of(lambda: run(states), args.repeats)
    r = run(states)
    iters = np.asarray(r.n_pivots) + np.asarray(r.n_pieces)
    n_piv = int(math.ceil(iters.mean()))
    rows, cols = tableau_shape(pool.contacts.points.shape[-2])
    T = jax.random.normal(jax.random.PRNGKey(1), (batch, rows, cols))
    one = jax.jit(lambda T: bare_loop(T, n_piv, args.chunk))
    t_bare = best_of(lambda: one(T), args.repeats)
    t_all = t_bare
    if n_dev > 1:
      sharded = jax.pmap(lambda T: bare_loop(T, n_piv, args.chunk))
      Ts = T.reshape(n_dev, batch // n_dev, rows, cols)
      t_all = best_of(lambda: sharded(Ts), args.repeats)
    bare_calls = [c for _, c in loop_bodies(one.lower(T).compile().as_text())[0]]
    engine_calls = [c for _, c in loop_bodies(run.lower(states).compile().as_text())[0]]
    print(f"| {k} | {rows} x {cols} | {iters.mean():.1f} / {iters.max()} | {batch / t_engine:,.0f} | {n_piv} "
          f"| {batch / t_bare:,.0f} | {t_bare / t_engine:.2f} | {batch / t_all:,.0f} "
          f"| {max(bare_calls)}; {' '.join(map(str, sorted(engine_calls)))} |")


if __name__ == "__main__":
  main()
