#!/usr/bin/env python
"""One LP per state: ``jax.vmap(simplex.solve)`` (an XLA loop) against ``simplex_kernel.solve`` (one Pallas kernel).

The LPs are LP (25) at ``alpha = 0`` of random stances of 2 flat feet (6 rows,
32 generators + ``ddalpha``: an 8 x 41 tableau), as in the "one LP" section of
``docs/benchmarks.md``; ``--pool`` distinct LPs are tiled to each batch size.
Both solvers start from the same batched ``simplex.init`` tableaux, so only the
solve is timed (median of warm calls, ``jax.block_until_ready``). Every kernel
result is compared with the loop's on the same device: statuses, pivot counts
and bases equal, and the largest difference of the (narrow) tableau and basic
values relative to the entry's size. On a CPU the kernel runs in Pallas's
interpret mode: a check, not a timing.

  python scripts/bench_lp_kernel.py --sizes 1000000 4000000 --blocks 1 2 4 --warps 1 2   # a GPU
  python scripts/bench_lp_kernel.py --sizes 2000 --blocks 1 16 --dtypes float64         # CPU check
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from bench import lp_data  # noqa: E402
from bench_core import time_warm  # noqa: E402
from capjax import simplex, simplex_kernel  # noqa: E402
from capjax.types import Config  # noqa: E402


def compare(ref: simplex.Solution, ker: simplex.Solution, layout: simplex.Layout) -> str:
  """Where the kernel's results differ from the loop's, in words.

  A narrow ``ker`` (``lp.rhs0`` set, as ``simplex_kernel.solve`` returns) is compared with the narrow form of
  ``ref``'s LP (``simplex.narrow``): its tableau and basic values, and the constraint rows' basis.
  """
  same = lambda a, b: bool(np.array_equal(np.asarray(a), np.asarray(b)))
  want, got = ref.lp, ker.lp
  if got.rhs0 is not None:
    want = simplex.narrow(want, layout, got.T.shape[-1])
  cat = lambda lp: np.concatenate([np.asarray(x, float).reshape(len(lp.T), -1) for x in (lp.T, lp.rhs0, lp.rhs1)
                                   if x is not None], axis=1)
  Tr, Tk = cat(want), cat(got)
  rel = float(np.max(np.abs(Tr - Tk) / (1.0 + np.abs(Tr))))
  m = layout.n_rows
  return (f"status {'=' if same(ref.status, ker.status) else 'DIFFER'}, pivots "
          f"{'=' if same(ref.n_pivots, ker.n_pivots) else 'DIFFER'}, basis "
          f"{'=' if same(want.basis[:, :m], got.basis[:, :m]) else 'DIFFER'}, max |dT|/(1+|T|) {rel:.1e}")


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
  p.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
  p.add_argument("--blocks", type=int, nargs="+", default=[1, 2, 4])
  p.add_argument("--warps", type=int, nargs="+", default=[1])
  p.add_argument("--pool", type=int, default=10_000, help="distinct LPs, tiled to each size")
  p.add_argument("--min-time", type=float, default=1.0)
  args = p.parse_args()
  print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}", flush=True)
  W, a, b0 = lp_data(args.pool, 0)
  cfg = Config()
  layout = simplex.Layout(n_lam=W.shape[-1])
  for dtype_name in args.dtypes:
    dt = jnp.dtype(dtype_name)
    tol = cfg.tol(dt)
    init = jax.jit(jax.vmap(lambda W, a, b0: simplex.init(W, a, b0, jnp.zeros_like(b0), 0.0, 1.0, tol)))
    pool = init(*(jnp.asarray(x, dt) for x in (W, a, b0)))
    loop = jax.jit(jax.vmap(lambda lp: simplex.solve(lp, layout, tol, cfg.max_iterations, cfg.bland_after)))
    for n in args.sizes:
      idx = jnp.arange(n) % args.pool
      lp = jax.block_until_ready(jax.tree_util.tree_map(lambda x: x[idx], pool))
      rows = [("loop", loop)]
      for blk in args.blocks:
        for w in args.warps:
          rows.append((f"kernel block {blk} nw {w}", jax.jit(kernel_solver(blk, w, layout, tol, cfg))))
      ref = None
      for name, fn in rows:
        t0 = time.perf_counter()
        try:
          out = jax.block_until_ready(fn(lp))
        except Exception as e:  # a configuration Triton cannot compile is reported, not fatal
          print(f"{dtype_name} n={n} {name}: failed: {type(e).__name__}: {str(e)[:300]}", flush=True)
          continue
        first = time.perf_counter() - t0
        warm = float(np.median(time_warm(lambda: jax.block_until_ready(fn(lp)), args.min_time, 10 * args.min_time)))
        if ref is None:
          ref = out
          piv = np.asarray(out.n_pivots)
          print(f"{dtype_name} n={n}: pivots mean / max {piv.mean():.1f} / {piv.max()}, statuses "
                f"{np.bincount(np.asarray(out.status), minlength=4).tolist()}", flush=True)
        same = "" if out is ref else "; " + compare(ref, out, layout)
        print(f"{dtype_name} n={n} {name}: first call {first:.2f} s, warm {warm * 1e3:.2f} ms, "
              f"{n / warm:,.0f} LPs/s{same}", flush=True)


def kernel_solver(block, warps, layout, tol, cfg):
  """The kernel with these launch settings, as a function of a batched LP."""
  return lambda lp: simplex_kernel.solve(lp, layout, tol, cfg.max_iterations, cfg.bland_after, block=block,
                                         num_warps=warps)


if __name__ == "__main__":
  main()
