#!/usr/bin/env python
"""The engine's primal pricing rule, Dantzig's (the engine's) against exact steepest edge: pivots and CPU time.

Steepest edge prices column ``j`` by ``d_j / sqrt(1 + |B^-1 a_j|^2)``; in a dense
tableau ``B^-1 a_j`` is the column itself, so the rule costs one more reduction
over the rows per pricing, and in many LPs it saves pivots. This script passes
it as ``price`` to every :func:`capjax.simplex.primal_choice` of the engine
(the ratio test, tie-breaks and Bland's fallback unchanged) for the measurement only, and reports, on the same
random states: pivots per state, process CPU time per 10,000 states (warm
calls, best of 3, the two rules alternated ``--pairs`` times; CPU time, which
other tenants' steal time does not inflate) and whether the statuses agree;
and first the pivots of ``simplex.solve`` alone on the LPs (25) at ``alpha = 0``
of the "one LP" benchmark (``--lps`` random stances of 2 flat feet).

  python scripts/pricing_rule.py --contacts 2 4      # docs/benchmarks.md, item 15
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import capjax  # noqa: E402
from _common import machine  # noqa: E402
from bench import lp_data  # noqa: E402
from gpu_quick import tiled  # noqa: E402
from capjax import scenarios, simplex  # noqa: E402

_DANTZIG = simplex.primal_choice


def steepest_edge(T, d):
  """The steepest-edge key of every column: ``d_j / sqrt(1 + |B^-1 a_j|^2)``, the column being ``B^-1 a_j``."""
  return d / jnp.sqrt(1.0 + jnp.sum(T[:-2] ** 2, axis=0))


@contextlib.contextmanager
def _pricing(rule: str):
  simplex.primal_choice = functools.partial(_DANTZIG, price=steepest_edge) if rule == "steepest" else _DANTZIG
  try:
    yield
  finally:
    simplex.primal_choice = _DANTZIG


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--contacts", type=int, nargs="+", default=[2, 4])
  p.add_argument("--pool", type=int, default=2048, help="distinct random states (PRNGKey(5)), tiled to --states")
  p.add_argument("--states", type=int, default=32768)
  p.add_argument("--pairs", type=int, default=2)
  p.add_argument("--lps", type=int, default=10_000, help="LPs (25) for simplex.solve alone (0: skip)")
  args = p.parse_args()
  config = capjax.Config(chunk_size=1024, compact=4)
  print(f"# {machine()}; float64, {args.states} states tiled from {args.pool}, {config.chunk_size=}, "
        f"{config.compact=}")
  if args.lps:
    W, a, b0 = (jnp.asarray(x) for x in lp_data(args.lps, 0))
    layout, tol = simplex.Layout(W.shape[-1]), config.tol(jnp.float64)
    lp = jax.vmap(simplex.init, in_axes=(0, 0, 0, 0, None, None, None))(W, a, b0, jnp.zeros_like(b0), 0.0, 1.0, tol)
    for rule in ("dantzig", "steepest"):
      with _pricing(rule):
        sol = jax.jit(jax.vmap(lambda l: simplex.solve(l, layout, tol, config.max_iterations, config.bland_after)))(lp)
      n = np.asarray(sol.n_pivots)
      print(f"LP (25) alone, {rule}: {n.mean():.2f} / {n.max()} pivots (mean / max) on {n.size} LPs, "
            f"statuses {np.bincount(np.asarray(sol.status), minlength=4).tolist()} (optimal, infeasible, unbounded, cap)")
  print("| contacts | rule | pivots mean / max | CPU s per 10,000 states (one per pair) |")
  print("| --- | --- | --- | --- |")
  for K in args.contacts:
    st = tiled(scenarios.random_multi_contact(jax.random.PRNGKey(5), args.pool, K), args.states, jnp.float64)
    fns, res = {}, {}
    for rule in ("dantzig", "steepest"):
      with _pricing(rule):
        jax.clear_caches()  # the engine's inner jit would reuse the other rule's trace
        fns[rule] = jax.jit(lambda s: capjax.capturability(*s, config=config)).lower(st).compile()
      res[rule] = jax.block_until_ready(fns[rule](st))
    times = {rule: [] for rule in fns}
    for _ in range(args.pairs):
      for rule, f in fns.items():
        best = np.inf
        for _ in range(3):
          t0 = time.process_time()
          jax.block_until_ready(f(st))
          best = min(best, time.process_time() - t0)
        times[rule].append(best / args.states * 1e4)
    for rule in fns:
      n = np.asarray(res[rule].n_pivots)
      print(f"| {K} | {rule} | {n.mean():.2f} / {n.max()} | {', '.join(f'{t:.3f}' for t in times[rule])} |")
    same = np.asarray(res["dantzig"].status) == np.asarray(res["steepest"].status)
    print(f"| {K} | statuses equal | {same.mean():.2%} of {same.size} | |")


if __name__ == "__main__":
  main()
