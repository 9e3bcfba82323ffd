#!/usr/bin/env python
"""States per second of sharded labelling (:mod:`capjax.sharding`) on 1 .. N local devices.

For every device count ``d`` (``--devices``, default every count from 1 to all
local devices) it labels the same batch of random states
(:func:`capjax.scenarios.random_multi_contact`) with :func:`capjax.label_sharded`
on a mesh of the first ``d`` devices, and the recorded states of one batch of
MJX push rollouts (flat scene) with
:func:`capjax.sharding.label_rollout_sharded` (engine and capture-point
baselines). Each is timed by its first call (compilation included) and by the
best of ``--repeats`` warm calls; it reports states/s, the speed-up over one
device and the scaling efficiency (speed-up / ``d``), as a Markdown table on
stdout and in ``--out``, with the machine and the device kind.

The split unit is the engine chunk (``Config.chunk_size``, see
:mod:`capjax.sharding`): a device gets at least two, so a batch spreads over
``d`` devices only from ``2 d`` chunks on. ``--engine-chunk auto`` (default)
takes the backend's default chunk, or less where the batch would leave
devices idle (``batch / (2 N)``); every device count runs with the same
chunk, so the efficiency measures the sharding alone.

On CPU, forced host devices (``XLA_FLAGS=--xla_force_host_platform_device_count=N``)
each run their slice on a thread of their own, so with one device per core they
measure how much of the machine's cores one device leaves unused (pass
``--all-cpus --skip-mjx``). Otherwise the script pins itself to one core for the
MJX rollout (as ``capjax label`` does, see :mod:`capjax.mjx.experiment`).

  XLA_FLAGS=--xla_force_host_platform_device_count=2 python scripts/bench_sharded.py --batch 100000 \
      --contacts 2 --skip-mjx --all-cpus --engine-chunk 1024 --compact 4     # a 2-core CPU
  python scripts/bench_sharded.py --batch 4000000 --envs 1024 --steps 500     # several GPUs
"""

from __future__ import annotations

import argparse
import datetime
import shlex
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _args(argv=None):
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
  ap.add_argument("--batch", type=int, default=20_000, help="random states for the engine (default 20000)")
  ap.add_argument("--contacts", type=int, default=3, help="contacts per random state (default 3)")
  ap.add_argument("--devices", default="all", help="comma-separated device counts, or 'all' (1 .. N)")
  ap.add_argument("--engine-chunk", default="auto", help="Config.chunk_size, or 'auto' (see above)")
  ap.add_argument("--chunk-size", type=int, default=None, help="states per device per call (default: one call)")
  ap.add_argument("--compact", type=int, default=None, help="Config.compact (default: the engine's auto)")
  ap.add_argument("--compact-levels", type=int, default=None, help="Config.compact_levels (default: the engine's)")
  ap.add_argument("--repeats", type=int, default=3, help="warm calls per measurement (best is kept)")
  ap.add_argument("--envs", type=int, default=32, help="MJX rollouts (default 32)")
  ap.add_argument("--steps", type=int, default=100, help="simulated steps per rollout (default 100)")
  ap.add_argument("--record-every", type=int, default=5, help="record stride [steps] (default 5)")
  ap.add_argument("--baselines", default="all", choices=("all", "push", "none"), help="capture-point margins")
  ap.add_argument("--skip-mjx", action="store_true", help="the engine only")
  ap.add_argument("--float32", action="store_true", help="float32 (default float64)")
  ap.add_argument("--all-cpus", action="store_true", help="do not pin to one core on CPU")
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--out", default="out/bench_sharded.md", help="Markdown report (default out/bench_sharded.md)")
  return ap.parse_args(argv)


def main(argv=None) -> int:
  args = _args(argv)
  if not args.skip_mjx and not args.all_cpus:
    from capjax.mjx.experiment import pin_to_one_cpu
    pin_to_one_cpu()  # before JAX starts its CPU backend; does nothing on accelerators
  import jax
  jax.config.update("jax_enable_x64", not args.float32)
  import numpy as np

  import capjax
  from capjax import sharding
  from _common import machine

  local = jax.local_devices()
  counts = list(range(1, len(local) + 1)) if args.devices == "all" else [int(c) for c in args.devices.split(",")]
  if max(counts) > len(local) or min(counts) < 1:
    raise SystemExit(f"--devices {args.devices}: this process has {len(local)} devices")
  n_max = max(counts)
  dtype = np.float32 if args.float32 else np.float64

  def config_for(n_states, k):
    # k: the states' contact points; the backend's default chunk depends on it (a memory bound).
    if args.engine_chunk != "auto":
      return capjax.Config(chunk_size=int(args.engine_chunk), compact=args.compact,
                           compact_levels=args.compact_levels)
    base_chunk = capjax.Config().chunk(dtype, k)
    return capjax.Config(chunk_size=max(1, min(base_chunk, n_states // (2 * n_max))), compact=args.compact,
                         compact_levels=args.compact_levels)

  meshes = {d: jax.make_mesh((d,), ("batch",), devices=local[:d]) for d in counts}
  rows = []

  def measure(part, n_states, config, call):
    ref = None
    for d in counts:
      t0 = time.perf_counter()
      out = call(meshes[d])
      first = time.perf_counter() - t0
      warm = []
      for _ in range(args.repeats):
        t0 = time.perf_counter()
        call(meshes[d])
        warm.append(time.perf_counter() - t0)
      best = min(warm)
      rate = n_states / best
      ref = rate if ref is None and d == counts[0] else ref
      speedup = rate / ref * counts[0]
      rows.append(dict(part=part, devices=d, kind=local[0].device_kind, states=n_states, chunk=config.chunk(),
                       first=first, warm=best, rate=rate, speedup=speedup, efficiency=speedup / d))
      print(f"{part}: {d} device(s): {best:.3f} s warm, {rate:,.0f} states/s", flush=True)
      del out

  # The engine on random states.
  state = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(args.seed), args.batch, args.contacts)
  state = jax.tree_util.tree_map(np.asarray, state)
  cfg = config_for(args.batch, state.contacts.points.shape[-2])
  measure("engine", args.batch, cfg,
          lambda mesh: capjax.label_sharded(state, mesh=mesh, chunk_size=args.chunk_size, config=cfg))

  if not args.skip_mjx:
    from capjax.mjx import rollout, scenes
    model = scenes.load_scene("flat")
    basis = rollout.push_basis(model)
    qvel0 = rollout.sample_pushes(jax.random.PRNGKey(args.seed), basis, args.envs, 1.0)
    traj = rollout.make_rollout(model, args.steps, record_every=args.record_every)(qvel0)
    traj = jax.tree_util.tree_map(np.asarray, traj)
    n_states = int(traj.slide.size)
    cfg = config_for(n_states, traj.state.contacts.points.shape[-2])
    measure(f"MJX rollout labels (baselines {args.baselines})", n_states, cfg,
            lambda mesh: sharding.label_rollout_sharded(traj, mesh=mesh, chunk_size=args.chunk_size, config=cfg,
                                                        baselines=args.baselines))

  dtype = "float32" if args.float32 else "float64"
  command = " ".join(["python", "scripts/bench_sharded.py"] + [shlex.quote(a) for a in (argv or sys.argv[1:])])
  lines = [
      "# Sharded labelling throughput", "",
      f"- machine: {machine()}",
      f"- date: {datetime.date.today().isoformat()}",
      f"- command: `{command}`",
      f"- {dtype}; {args.contacts} contacts per random state; best of {args.repeats} warm calls"
      + ("" if args.skip_mjx else f"; MJX: {args.envs} pushes x {args.steps} steps of the flat scene, one state "
                                  f"every {args.record_every} steps"),
  ]
  if local[0].platform == "cpu" and len(local) > 1:
    lines.append(f"- {len(local)} forced host devices on {_cores()} CPU core(s): each device runs its slice on a "
                 "thread of its own, so the speed-up is how much of the cores one device leaves idle, not a "
                 "scaling result of separate devices")
  lines += ["",
            "| part | devices | device kind | states | engine chunk | first call [s] | warm [s] | states/s "
            "| speed-up | efficiency |",
            "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
  for r in rows:
    lines.append(f"| {r['part']} | {r['devices']} | {r['kind']} | {r['states']} | {r['chunk']} | {r['first']:.2f} "
                 f"| {r['warm']:.3f} | {r['rate']:,.0f} | {r['speedup']:.2f} | {r['efficiency']:.0%} |")
  text = "\n".join(lines) + "\n"
  print("\n" + text)
  if args.out:
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"written: {out}")
  return 0


def _cores() -> int:
  import os
  return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


if __name__ == "__main__":
  sys.exit(main())
