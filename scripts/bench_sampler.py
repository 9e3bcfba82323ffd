#!/usr/bin/env python
"""How long ``capjax.scenarios.random_multi_contact`` takes, and a digest of what it drew.

Times each ``(n, n_contacts)`` twice in one process: the first call includes
the compilation of the sampler's static-equilibrium check, the second does not
(a new ``n`` with a stance size already seen compiles only the sampler's small
array ops). Wall and process CPU seconds are printed with a SHA-256 of the
pool's arrays, so two versions of the sampler can be checked to draw the same
states (run this script on each checkout and compare the digests).

  python scripts/bench_sampler.py --n 100000 --contacts 2     # docs/benchmarks.md, item 17
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from capjax import scenarios  # noqa: E402
from _common import machine  # noqa: E402


def digest(state) -> str:
  """SHA-256 (first 16 hex digits) of every array of a :class:`capjax.CentroidalState`, in pytree order."""
  h = hashlib.sha256()
  for leaf in jax.tree_util.tree_leaves(state):
    h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
  return h.hexdigest()[:16]


def main(argv=None) -> None:
  ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  ap.add_argument("--n", type=int, nargs="+", default=[100_000], help="stances per call")
  ap.add_argument("--contacts", type=int, nargs="+", default=[2])
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--coplanar", action="store_true")
  args = ap.parse_args(argv)
  print(machine())
  print("| n | contacts | call | wall [s] | CPU [s] | digest |\n| ---: | ---: | --- | ---: | ---: | --- |")
  for k in args.contacts:
    for n in args.n:
      for call in ("first", "second"):
        t, p = time.perf_counter(), time.process_time()
        st = scenarios.random_multi_contact(jax.random.PRNGKey(args.seed), n, k, coplanar=args.coplanar)
        jax.block_until_ready(st)
        wall, cpu = time.perf_counter() - t, time.process_time() - p
        print(f"| {n} | {k} | {call} | {wall:.1f} | {cpu:.1f} | {digest(st)} |", flush=True)


if __name__ == "__main__":
  main()
