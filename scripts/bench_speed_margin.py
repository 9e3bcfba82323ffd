#!/usr/bin/env python
"""States/s of ``capjax.speed_margin`` beside ``capjax.capturability``'s on the same states; engine calls per state.

The states: the stances of ``capjax.scenarios.random_multi_contact`` (static
CoMs) with CoM velocities uniform in ``[-1.5, 1.5]^3`` m/s. Each timing is the
median of ``--reps`` warm calls (compilation apart, reported as the first call).

  python scripts/bench_speed_margin.py --contacts 2 3 --batch 4096
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _common import machine  # noqa: E402


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--contacts", type=int, nargs="+", default=[2, 3])
  p.add_argument("--batch", type=int, default=4096)
  p.add_argument("--reps", type=int, default=3)
  p.add_argument("--float32", action="store_true")
  args = p.parse_args(argv)
  import jax
  if not args.float32:
    jax.config.update("jax_enable_x64", True)
  import jax.numpy as jnp
  import numpy as np

  import capjax
  print(f"machine: {machine()}")
  print("| contacts | dtype | batch | capturability [states/s] | speed_margin [states/s] | ratio | "
        "evaluations/state mean / max | first call speed_margin [s] |")
  print("|---|---|---|---|---|---|---|---|")
  for n_contacts in args.contacts:
    st = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(n_contacts), args.batch, n_contacts)
    v = jax.random.uniform(jax.random.PRNGKey(100 + n_contacts), (args.batch, 3), st.com.dtype, -1.5, 1.5)
    st = capjax.CentroidalState(com=st.com, com_vel=v, mass=st.mass, contacts=st.contacts)
    eng = jax.jit(lambda s: capjax.capturability(s))
    sm = jax.jit(lambda s: capjax.speed_margin(s))

    def timed(f):
      t0 = time.perf_counter()
      out = jax.block_until_ready(f(st))
      return out, time.perf_counter() - t0

    _, _ = timed(eng)
    t_eng = statistics.median(timed(eng)[1] for _ in range(args.reps))
    r, first = timed(sm)
    t_sm = statistics.median(timed(sm)[1] for _ in range(args.reps))
    n = np.asarray(r.n_evaluations)
    print(f"| {n_contacts} | {jnp.dtype(st.com.dtype).name} | {args.batch} | {args.batch / t_eng:,.0f} | "
          f"{args.batch / t_sm:,.0f} | {t_sm / t_eng:.1f} | {n.mean():.2f} / {n.max()} | {first:.1f} |", flush=True)


if __name__ == "__main__":
  main()
