#!/usr/bin/env python
"""Which construct of a simplex kernel the GPU's Triton compiler takes, one small kernel at a time.

On 2026-12-21 XLA's compilation of ``simplex_kernel.solve`` (then a kernel of its own) ended in a segmentation
fault on an H200 (jax 0.11.2). This script compiles and runs a ladder of kernels, each adding one construct (a
3-D block, a one-hot column or row read, the first-argmin, a ``while_loop`` carrying a block, the whole solve:
now ``simplex.solve_step`` in ``_kernel_loop.masked_while``), each in its own process so that a crash ends only
its own rung, and prints one line per rung: ``ok``, ``error`` (an exception, with its first line) or ``crash``
(the process's exit status).

  python scripts/pallas_probe.py                 # every rung, float32 and float64
  python scripts/pallas_probe.py --rung column   # one rung, in this process
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_WHILE = None  # jax.lax.while_loop while a solve rung replaces it
RUNGS = ["copy3d", "column", "row", "argmin", "while", "while_pivot", "solve_io", "solve_body", "solve_body2",
         "solve_fixed", "solve"]
# The solve's rungs replace ``jax.lax.while_loop`` while the kernel is traced: ``solve_io`` runs no iteration (the
# kernel's loads and stores alone), ``solve_body`` one call of the body without a loop, ``solve_body2`` two,
# ``solve_fixed`` the loop with its data-dependent stop removed (three trips); ``solve`` is the kernel itself.
_LOOPS = {
    "solve_fixed": lambda cond, body, init: _WHILE(lambda c: c[0] < 3, lambda c: (c[0] + 1, body(c[1])),
                                                   (0, init))[1],
    "solve_io": lambda cond, body, init: init,
    "solve_body": lambda cond, body, init: body(init),
    "solve_body2": lambda cond, body, init: body(body(init)),
}


def _column(T, j):
  """``T[s, :, j[s]]`` for every lane ``s`` of a block ``(S, R, C)``: ``(S, R)``; ``j`` a static int or ``(S, 1)``."""
  import jax
  import jax.numpy as jnp
  ci = jax.lax.broadcasted_iota(jnp.int32, T.shape, 2)
  j = j if isinstance(j, int) else j[:, :, None]
  return jnp.sum(jnp.where(ci == j, T, 0.0), axis=2)


def _row(T, r):
  """``T[s, r[s], :]`` for every lane ``s``: ``(S, C)``; ``r`` a static int or ``(S, 1)``."""
  import jax
  import jax.numpy as jnp
  ri = jax.lax.broadcasted_iota(jnp.int32, T.shape, 1)
  r = r if isinstance(r, int) else r[:, :, None]
  return jnp.sum(jnp.where(ri == r, T, 0.0), axis=1)


def _first_argmin(v):
  """The first index of each lane's minimum of ``v`` (``(S, N)``), as ``(S, 1)``: two plain reductions."""
  import jax
  import jax.numpy as jnp
  best = jnp.min(v, axis=1, keepdims=True)
  idx = jax.lax.broadcasted_iota(jnp.int32, v.shape, 1)
  return jnp.min(jnp.where(v == best, idx, v.shape[1]), axis=1, keepdims=True)


def _rung(name: str, dtype_name: str, block: int):
  """Compile and run rung ``name``; raises on a wrong result."""
  sys.path.insert(0, str(REPO))
  import jax
  import jax.numpy as jnp
  import numpy as np
  from jax.experimental import pallas as pl
  from jax.experimental.pallas import triton as pl_triton

  from capjax import simplex_kernel

  dt = jnp.dtype(dtype_name)
  S, R, C, B = block, 8, 64, 4 * block
  rng = np.random.default_rng(0)
  T = jnp.asarray(rng.normal(size=(B, R, C)), dt)
  spec3 = pl.BlockSpec((S, R, C), lambda i: (i, 0, 0))
  spec1 = pl.BlockSpec((S, 1), lambda i: (i, 0))

  def call(kernel, outs, *args, specs):
    return pl.pallas_call(kernel, out_shape=outs, grid=(B // S,), in_specs=specs[0], out_specs=specs[1],
                          compiler_params=pl_triton.CompilerParams(num_warps=4),
                          interpret=jax.default_backend() != "gpu")(*args)

  if name == "copy3d":
    def k(t, o):
      o[...] = t[...] + 1
    out = call(k, jax.ShapeDtypeStruct(T.shape, dt), T, specs=([spec3], spec3))
    np.testing.assert_allclose(out, T + 1)
    return
  if name in ("column", "row"):
    fn = (lambda t: _column(t, 3)) if name == "column" else (lambda t: _row(t, 3))
    ref = T[:, :, 3] if name == "column" else T[:, 3, :]
    shape = ref.shape[1:]
    spec = pl.BlockSpec((S,) + shape, lambda i: (i, 0))

    def k(t, o):
      o[...] = fn(t[...])
    out = call(k, jax.ShapeDtypeStruct(ref.shape, dt), T, specs=([spec3], spec))
    np.testing.assert_allclose(out, ref)
    return
  if name == "argmin":
    def k(t, o):
      o[...] = _first_argmin(_row(t[...], 2))
    out = call(k, jax.ShapeDtypeStruct((B, 1), jnp.int32), T, specs=([spec3], spec1))
    np.testing.assert_array_equal(out[:, 0], np.argmin(np.asarray(T[:, 2, :]), axis=1))
    return
  if name in ("while", "while_pivot"):
    def k(t, o, n_out):
      def body(c):
        step, x, n = c
        if name == "while_pivot":
          r = _first_argmin(_column(x, 0))
          j = _first_argmin(_row(x, 0))
          col = _column(x, j)
          ri = jax.lax.broadcasted_iota(jnp.int32, (S, R), 1)
          er = (ri == r).astype(dt)
          x = x - (col - er)[:, :, None] * (_row(x, r) * 0.5)[:, None, :]
        else:
          x = x * 0.5
        return step + 1, x, n + 1
      _, x, n = jax.lax.while_loop(lambda c: c[0] < 5, body, (jnp.int32(0), t[...], jnp.zeros((S, 1), jnp.int32)))
      o[...] = x
      n_out[...] = n
    out, n = call(k, (jax.ShapeDtypeStruct(T.shape, dt), jax.ShapeDtypeStruct((B, 1), jnp.int32)), T,
                  specs=([spec3], (spec3, spec1)))
    assert np.all(np.asarray(n) == 5) and np.all(np.isfinite(np.asarray(out)))
    return
  if name.startswith("solve"):
    sys.path.insert(0, str(REPO / "scripts"))
    from bench import lp_data

    from capjax import simplex
    from capjax.types import Config
    W, a, b0 = lp_data(256, 0)
    cfg = Config()
    tol = cfg.tol(dt)
    layout = simplex.Layout(n_lam=W.shape[-1])
    lp = jax.jit(jax.vmap(lambda W, a, b0: simplex.init(W, a, b0, jnp.zeros_like(b0), 0.0, 1.0, tol)))(
        *(jnp.asarray(x, dt) for x in (W, a, b0)))
    ref = jax.jit(jax.vmap(lambda lp: simplex.solve(lp, layout, tol, cfg.max_iterations, cfg.bland_after)))(lp)
    global _WHILE
    _WHILE = loop = jax.lax.while_loop
    jax.lax.while_loop = _LOOPS.get(name, loop)
    try:
      ker = jax.block_until_ready(jax.jit(lambda lp: simplex_kernel.solve(
          lp, layout, tol, cfg.max_iterations, cfg.bland_after, block=block))(lp))
    finally:
      jax.lax.while_loop = loop
    if name == "solve":
      np.testing.assert_array_equal(ker.status, ref.status)
    return
  raise ValueError(name)


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--rung", choices=RUNGS)
  p.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
  p.add_argument("--block", type=int, default=8)
  p.add_argument("--x64", choices=["on", "off"], default="on")
  args = p.parse_args()
  if args.rung:
    import jax
    jax.config.update("jax_enable_x64", args.x64 == "on")
    _rung(args.rung, args.dtypes[0], args.block)
    return
  for x64 in ("off", "on"):
    for dtype_name in args.dtypes:
      if dtype_name == "float64" and x64 == "off":
        continue
      for rung in RUNGS:
        cmd = [sys.executable, __file__, "--rung", rung, "--dtypes", dtype_name, "--block", str(args.block),
               "--x64", x64]
        p_ = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if p_.returncode == 0:
          what = "ok"
        else:
          err = [ln for ln in p_.stderr.splitlines() if ln.strip() and not ln.startswith((" ", "Traceback"))
                 and "JAX has removed its internal frames" not in ln]
          what = (f"crash (exit {p_.returncode})" if p_.returncode < 0 or p_.returncode > 1 else "error") + \
              (f": {err[-1][:300]}" if err else "")
        print(f"x64 {x64:3} {dtype_name:8} {rung:12} {what}", flush=True)


if __name__ == "__main__":
  main()
