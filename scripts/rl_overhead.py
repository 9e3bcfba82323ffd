#!/usr/bin/env python
"""What the capjax RL terms cost per env step: ``PushRecoveryEnv.step`` with and without ``CapturabilityWrapper``.

For one batch size, times ``--steps`` env steps of ``--batch`` pushed humanoids
(``jax.vmap`` over envs, ``lax.scan`` over steps, zero residual actions, no
resets) for the plain env and for the wrapped one, and the capjax terms alone
on the same batch of stepped states (``capjax.rl.capjax_terms``: the bridge and
one engine call per state). Each timing is the best of ``--repeats`` warm calls
(``jax.block_until_ready``); compilation is reported apart. Prints the device
kind (``jax.devices()[0].device_kind``) and, with ``--json``, writes the numbers.

  python scripts/rl_overhead.py --batch 4096 --steps 20          # an accelerator
  python scripts/rl_overhead.py --batch 64 --steps 5             # CPU (pinned to one core)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
  sys.path.insert(0, str(REPO))


def _best(fn, arg, repeats: int):
  import jax
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn(arg))
  first = time.perf_counter() - t0
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(arg))
    times.append(time.perf_counter() - t0)
  return out, first, min(times)


def main(argv: Optional[List[str]] = None) -> Dict[str, Any]:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--batch", type=int, default=1024)
  ap.add_argument("--steps", type=int, default=10, help="env steps per timed call")
  ap.add_argument("--n-frames", type=int, default=5, help="physics steps (2 ms) per env step")
  ap.add_argument("--repeats", type=int, default=3)
  ap.add_argument("--max-reversals", type=int, default=2, help="capjax.Config.max_reversals of the terms")
  ap.add_argument("--float64", action="store_true")
  ap.add_argument("--all-cpus", action="store_true", help="do not pin the process to one CPU core")
  ap.add_argument("--json", help="write the numbers here")
  args = ap.parse_args(argv)

  from capjax.mjx import experiment
  if not args.all_cpus:
    experiment.pin_to_one_cpu()
  import jax
  if args.float64:
    jax.config.update("jax_enable_x64", True)
  import jax.numpy as jnp

  from capjax import rl
  from capjax.types import Config

  base = rl.PushRecoveryEnv("flat", n_frames=args.n_frames)
  cfg = rl.TermsConfig(engine=Config(max_reversals=args.max_reversals))
  wrapped = rl.CapturabilityWrapper(base, cfg)
  keys = jax.random.split(jax.random.PRNGKey(0), args.batch)
  dev = jax.devices()[0]
  out: Dict[str, Any] = {"device_kind": dev.device_kind, "platform": dev.platform, "batch": args.batch,
                         "steps": args.steps, "n_frames": args.n_frames, "max_reversals": args.max_reversals,
                         "dtype": "float64" if args.float64 else "float32", "jax": jax.__version__}
  print(f"device: {dev.platform} ({dev.device_kind}), batch {args.batch}, {args.steps} steps x {args.n_frames} "
        f"physics steps, {out['dtype']}", flush=True)
  stepped = None
  for name, env in (("env", base), ("env_with_capjax", wrapped)):
    state = jax.jit(jax.vmap(env.reset))(keys)
    actions = jnp.zeros((args.batch, env.action_size), state.obs.dtype)

    def run(s, env=env, actions=actions):
      return jax.lax.scan(lambda s, _: (jax.vmap(env.step)(s, actions), None), s, None, length=args.steps)[0]

    final, first, best = _best(jax.jit(run), state, args.repeats)
    us = 1e6 * best / (args.batch * args.steps)
    out[name] = {"first_call_s": first, "best_s": best, "us_per_env_step": us}
    print(f"{name}: {us:.2f} us per env step (best of {args.repeats}: {best:.3f} s; first call {first:.1f} s)",
          flush=True)
    stepped = final.data if stepped is None else stepped
  terms = jax.jit(jax.vmap(lambda d: rl.capjax_terms(base.mjx_model, d, config=cfg).reward))
  _, first, best = _best(terms, stepped, args.repeats)
  out["terms_only"] = {"first_call_s": first, "best_s": best, "us_per_state": 1e6 * best / args.batch}
  out["overhead_ratio"] = out["env_with_capjax"]["us_per_env_step"] / out["env"]["us_per_env_step"]
  print(f"capjax terms alone: {1e6 * best / args.batch:.2f} us per state (first call {first:.1f} s); "
        f"env step with / without the terms: {out['overhead_ratio']:.3f}", flush=True)
  if args.json:
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
  return out


if __name__ == "__main__":
  main()
