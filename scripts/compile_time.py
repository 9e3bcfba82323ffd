#!/usr/bin/env python
"""Where a first call of ``capjax.capturability`` spends its time: tracing, XLA compilation, the run.

    python scripts/compile_time.py [--contacts 2 4] [--sizes 512 100352] [--repeats 3] [--lower-only | --sharded]

For every contact count and batch size it clears JAX's caches and times, on
random stances (:func:`capjax.scenarios.random_multi_contact`, a pool of 600
tiled), ``jax.jit(capturability).lower(...)`` (Python tracing and lowering to
StableHLO), ``.compile()`` (XLA), and one run of the compiled program, in wall
and process CPU time (XLA's CPU compiler uses more than one thread, so its CPU
time exceeds its wall time; CPU time is what steal time on a shared machine
does not inflate). It also counts the compiled program's ``while`` loops (each
loop body is compiled on its own, so their number sets the compile time).
Each figure is the best of ``--repeats``; one Markdown table on stdout.

``--sharded`` times instead a whole first call of :func:`capjax.label_sharded`
on host arrays over all local devices (checks, tracing, compilation and the
run; with ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` a CPU has two).

To compare two versions of the engine, run it from each checkout, alternating
(``PYTHONPATH=OTHER_CHECKOUT python scripts/compile_time.py ...``): the table
names the ``capjax`` it imported and that tree's git revision.
"""

from __future__ import annotations

import argparse
import subprocess
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import capjax  # noqa: E402
from capjax import scenarios  # noqa: E402
# scripts/ is on sys.path when run as a script
from _common import machine  # noqa: E402
from gpu_quick import tiled  # noqa: E402


def first_call(args, config: capjax.Config, lower_only: bool = False) -> dict:
  """Wall and CPU seconds of tracing + lowering, compiling and one run, with JAX's caches cleared first."""
  jax.clear_caches()
  fn = jax.jit(lambda c, v, k, m: capjax.capturability(c, v, k, m, config=config))
  w0, c0 = time.perf_counter(), time.process_time()
  lowered = fn.lower(*args)
  w1, c1 = time.perf_counter(), time.process_time()
  out = dict(lower_wall=w1 - w0, lower_cpu=c1 - c0)
  if lower_only:
    return out
  compiled = lowered.compile()
  w2, c2 = time.perf_counter(), time.process_time()
  jax.block_until_ready(compiled(*args))
  w3 = time.perf_counter()
  return dict(out, compile_wall=w2 - w1, compile_cpu=c2 - c1, run_wall=w3 - w2,
              loops=compiled.as_text().count(" while("))


def sharded_first_call(args) -> dict:
  """Wall and CPU seconds of a first call of ``label_sharded`` on host arrays, with JAX's caches cleared first."""
  jax.clear_caches()
  host = jax.tree_util.tree_map(np.asarray, args)
  w0, c0 = time.perf_counter(), time.process_time()
  capjax.label_sharded(*host)
  return dict(first_wall=time.perf_counter() - w0, first_cpu=time.process_time() - c0)


def revision(path: Path) -> str:
  """The checkout's git revision, marked ``+changes`` where its ``capjax/`` differs from it."""
  git = lambda *a: subprocess.run(["git", "-C", str(path), *a], capture_output=True, text=True, check=True).stdout
  try:
    rev = git("rev-parse", "--short", "HEAD").strip()
    return rev + (" +changes" if git("status", "--porcelain", "--", "capjax").strip() else "")
  except (OSError, subprocess.CalledProcessError):
    return "unknown"


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--contacts", type=int, nargs="+", default=[2, 4])
  ap.add_argument("--sizes", type=int, nargs="+", default=[512, 100_352],
                  help="batch sizes (default 512: no tail compaction; 100352: with it)")
  ap.add_argument("--repeats", type=int, default=3, help="fresh first calls per setting (the best is kept)")
  ap.add_argument("--float32", action="store_true")
  ap.add_argument("--lower-only", action="store_true", help="time the tracing and lowering only (seconds, not minutes)")
  ap.add_argument("--sharded", action="store_true", help="time a first call of label_sharded on all local devices")
  args = ap.parse_args(argv)
  dtype = jnp.float32 if args.float32 else jnp.float64
  tree = Path(capjax.__file__).resolve().parents[1]
  print(f"- machine: {machine()}\n- capjax: {tree} (revision {revision(tree)}), {jnp.dtype(dtype).name}, "
        f"best of {args.repeats} first calls per row\n")
  if args.sharded:
    print("| contacts | batch | devices | first call of label_sharded [s wall / CPU] |\n| ---: | ---: | ---: | --- |")
  else:
    print("| contacts | batch | trace + lower [s wall / CPU] | XLA compile [s wall / CPU] | run [s] | while loops |")
    print("| ---: | ---: | --- | --- | ---: | ---: |")
  for k in args.contacts:
    pool = scenarios.random_multi_contact(jax.random.PRNGKey(0), 600, k)
    for n in args.sizes:
      data = tiled(pool, n, dtype)
      if args.sharded:
        runs = [sharded_first_call(data) for _ in range(args.repeats)]
        best = {key: min(r[key] for r in runs) for key in runs[0]}
        print(f"| {k} | {n} | {len(jax.local_devices())} | {best['first_wall']:.2f} / {best['first_cpu']:.2f} |",
              flush=True)
        continue
      runs = [first_call(data, capjax.Config(), args.lower_only) for _ in range(args.repeats)]
      best = {key: min(r[key] for r in runs) for key in runs[0]}
      rest = ["-"] * 3 if args.lower_only else [f"{best['compile_wall']:.2f} / {best['compile_cpu']:.2f}",
                                                  f"{best['run_wall']:.2f}", str(best["loops"])]
      print(f"| {k} | {n} | {best['lower_wall']:.2f} / {best['lower_cpu']:.2f} | " + " | ".join(rest) + " |",
            flush=True)


if __name__ == "__main__":
  main()
