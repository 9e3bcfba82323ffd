"""Where an accelerator's time goes in one warm ``capjax.capturability`` call: a profile, by kernel.

    python scripts/gpu_profile.py [--n 1000000] [--dtype float32] [--kernel-block 1] [--trace-out DIR]

Traces one warm call with ``jax.profiler`` (a Perfetto trace) and prints the
device events' total time by name, largest first, with the wall time of the
call; ``--trace-out`` also keeps the trace (``perfetto_trace.json.gz``).
"""

from __future__ import annotations

import argparse
import collections
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import capjax  # noqa: E402
from _common import perfetto_events  # noqa: E402  (scripts/ is on sys.path when run as a script)
from gpu_quick import tiled  # noqa: E402


def main():
  p = argparse.ArgumentParser()
  p.add_argument("--n", type=int, default=1_000_000)
  p.add_argument("--dtype", default="float32")
  p.add_argument("--contacts", type=int, default=2)
  p.add_argument("--kernel-block", type=int, default=1)
  p.add_argument("--max-iterations", type=int, default=120)
  p.add_argument("--top", type=int, default=25)
  p.add_argument("--trace-out", default=None)
  args = p.parse_args()
  print(f"device: {jax.devices()[0].device_kind}", flush=True)
  pool = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(0), 2000, args.contacts)
  com, vel, ct, _ = tiled(pool, args.n, jnp.dtype(args.dtype))
  config = capjax.Config(kernel_block=args.kernel_block, max_iterations=args.max_iterations)
  fn = jax.jit(lambda com, vel, ct: capjax.capturability(com, vel, ct, config=config))
  for _ in range(3):
    jax.block_until_ready(fn(com, vel, ct))
  wall = []

  def call():
    t = time.perf_counter()
    jax.block_until_ready(fn(com, vel, ct))
    wall.append(time.perf_counter() - t)

  events = perfetto_events(call, args.trace_out)
  wall = wall[0]
  names = {(e.get("pid"), e.get("tid")): e["args"].get("name", "") for e in events
           if e.get("ph") == "M" and e.get("name") == "thread_name"}
  procs = {e.get("pid"): e["args"].get("name", "") for e in events
           if e.get("ph") == "M" and e.get("name") == "process_name"}
  total = collections.Counter()
  count = collections.Counter()
  for e in events:
    if e.get("ph") != "X" or "dur" not in e:
      continue
    where = procs.get(e.get("pid"), "")
    if "GPU" not in where and "/device:" not in where:
      continue
    key = (names.get((e.get("pid"), e.get("tid")), ""), e["name"][:90])
    total[key] += e["dur"]
    count[key] += 1
  if not total:
    print("no device events; the trace's processes:", sorted(set(procs.values())))
  print(f"{args.dtype}, K={args.contacts}, n={args.n}, {config}: wall {wall * 1e3:.1f} ms; "
        f"device events {sum(total.values()) / 1e3:.1f} ms (streams overlap)")
  print("| stream | event | calls | total [ms] |\n| --- | --- | ---: | ---: |")
  for (stream, name), us in total.most_common(args.top):
    print(f"| {stream} | `{name}` | {count[(stream, name)]} | {us / 1e3:.2f} |")


if __name__ == "__main__":
  main()
