#!/usr/bin/env python
"""The engine's chunk size (``Config.chunk_size``) on this machine: CPU time and states/s per batch.

A batch larger than one chunk runs as a ``lax.map`` over chunks, each a vmapped
solve that stops at its own slowest state; a chunk that is too small pays the
loops' per-iteration overhead (XLA's thunks) on few lanes, one that is too large
leaves the cache and waits longer for its slowest state. This script times
``capjax.capturability`` with each ``--chunks`` value (tail compaction at its
default: on from 4,096 states on CPU) on the same random states (``--pool``
distinct ones tiled to each ``--batches`` size), warm calls alternated over the
chunk sizes ``--rounds`` times, and reports per setting: the first call
(compilation and one run), process CPU time per 10,000 states (which other
tenants' steal time does not inflate; best of the rounds) and wall-clock states/s
(best and median of the rounds). It also checks that every chunk size gives the
same statuses and labels and margins within 1e-9 (the same state in solves of
different shapes may round differently, ``capjax.sharding``). With ``--function
support_polygon`` it times ``capjax.baselines.support_polygon`` of the same stances
instead (the other user of ``Config.chunk()``), checking counts, statuses and
vertices within 1e-9.

  python scripts/chunk_size.py --contacts 2 4 --batches 1000 10000 100000 --chunks 256 512 1024  # item 18
  python scripts/chunk_size.py --function support_polygon --contacts 2 4 --batches 1000 10000
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import capjax  # noqa: E402
from _common import machine  # noqa: E402
from gpu_quick import tiled  # noqa: E402
from capjax import scenarios  # noqa: E402

#: Fields compared across chunk sizes, (exactly, within 1e-9), per timed function.
_COMPARED = {"capturability": (("status", "capturable"), ("margin",)),
             "support_polygon": (("status", "count"), ("vertices",))}


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("--contacts", type=int, nargs="+", default=[2, 4])
  ap.add_argument("--batches", type=int, nargs="+", default=[1000, 10000, 100000])
  ap.add_argument("--chunks", type=int, nargs="+", default=[256, 1024])
  ap.add_argument("--pool", type=int, default=2000, help="distinct states per contact setting")
  ap.add_argument("--rounds", type=int, default=3, help="warm calls of each chunk size, alternated")
  ap.add_argument("--dtype", default="float64", choices=["float64", "float32"])
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--function", default="capturability", choices=sorted(_COMPARED))
  args = ap.parse_args(argv)
  print(f"machine: {machine()}; {args.function}, {args.dtype}; pool {args.pool}; rounds {args.rounds}", flush=True)
  print("| contacts | batch | chunk | first call [s] | CPU s per 10,000 (best) | states/s best / median |")
  print("| --- | ---: | ---: | ---: | ---: | ---: |")
  for k in args.contacts:
    key = jax.random.PRNGKey(args.seed + k)
    pool = scenarios.random_multi_contact(key, args.pool, n_contacts=k)
    for n in args.batches:
      com, vel, contacts, mass = tiled(pool, n, args.dtype)
      call = {"capturability": lambda cfg: capjax.capturability(com, vel, contacts, mass, config=cfg),
              "support_polygon": lambda cfg: capjax.baselines.support_polygon(contacts, config=cfg)}[args.function]
      fns = {c: lambda c=c: call(capjax.Config(chunk_size=c)) for c in args.chunks}
      first, results, cpu, wall = {}, {}, {c: [] for c in args.chunks}, {c: [] for c in args.chunks}
      for c, fn in fns.items():
        t = time.perf_counter()
        results[c] = jax.tree_util.tree_map(np.asarray, jax.block_until_ready(fn()))
        first[c] = time.perf_counter() - t
      for _ in range(args.rounds):
        for c, fn in fns.items():
          t, p = time.perf_counter(), time.process_time()
          jax.block_until_ready(fn())
          wall[c].append(time.perf_counter() - t)
          cpu[c].append(time.process_time() - p)
      base = results[args.chunks[0]]
      for c in args.chunks:
        r = results[c]
        exact, close = _COMPARED[args.function]
        same = (all(np.array_equal(getattr(r, f), getattr(base, f)) for f in exact)
                and all(np.allclose(getattr(r, f), getattr(base, f), rtol=1e-9, atol=1e-9) for f in close))
        print(f"| {k} | {n:,} | {c:,} | {first[c]:.1f} | {min(cpu[c]) / n * 1e4:.3f} | "
              f"{n / min(wall[c]):,.0f} / {n / statistics.median(wall[c]):,.0f} |"
              + ("" if same else f" DIFFERS from chunk {args.chunks[0]}"), flush=True)


if __name__ == "__main__":
  main()
