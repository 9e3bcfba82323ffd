"""MJX rollout labelling throughput against ``mjx.step`` itself, on the machine it runs on.

  python scripts/bench_mjx.py --scenes flat two_hands --batches 256 4096 --float32 --out out/bench_mjx

For each scene and batch: the controlled ``mjx.step`` alone, the rollout that
also extracts the centroidal state, ``capjax.capturability`` on the recorded
states and both capture-point margins, each timed warm (best of ``--repeats``,
compilation apart) by :func:`capjax.mjx.experiment.measure_throughput`. Writes
``bench_mjx.json`` and ``bench_mjx.md`` (a table naming the machine) to
``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _common import machine  # noqa: E402


def table(rows, command: str, host: str) -> str:
  lines = [f"Produced by `{command}` on {host}.", "",
           "`mjx.step` = the PD-controlled step alone [us per environment-step]; `rollout` = the same with the",
           "centroidal state extracted every step; `engine` = `capjax.capturability` on the recorded states;",
           "`engine / step` = the engine's time per state over `mjx.step`'s time per environment-step at the same",
           "batch (labelling every step costs this many steps); `label / sim` = labelling time over simulation",
           "time when one state in `record_every` steps is labelled.", "",
           "| scene | dtype | batch | steps | states | mjx.step [us/env-step] | rollout [us/env-step] | "
           "engine [states/s] | engine / step | label / sim | baselines [states/s] | compile step / engine [s] |",
           "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
  for r in rows:
    lines.append(f"| {r['scene']} | {r['dtype']} | {r['batch']} | {r['n_steps']} | {r['n_states']} | "
                 f"{r['us_per_env_step']:.3g} | {r['rollout_us_per_env_step']:.3g} | "
                 f"{r['engine_states_per_s']:,.0f} | {r['engine_state_vs_step']:.2f} | "
                 f"{r['labelling_vs_simulation']:.3f} | {r['baselines_states_per_s']:,.0f} | "
                 f"{r['step_only_first_s']:.0f} / {r['engine_first_s']:.0f} |")
  return "\n".join(lines)


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--scenes", nargs="+", default=["flat"])
  p.add_argument("--batches", type=int, nargs="+", default=[100])
  p.add_argument("--steps", type=int, default=100)
  p.add_argument("--record-every", type=int, default=5)
  p.add_argument("--repeats", type=int, default=2)
  p.add_argument("--float32", action="store_true", help="simulate and label in float32 (default float64)")
  p.add_argument("--out", type=Path, default=ROOT / "out" / "bench_mjx")
  p.add_argument("--all-cpus", action="store_true",
                 help="do not pin the process to one CPU core (on CPU, multi-threaded MJX rollouts can hang: "
                      "capjax.mjx.experiment)")
  args = p.parse_args(argv)
  if not args.all_cpus:
    from capjax.mjx.experiment import pin_to_one_cpu
    pin_to_one_cpu()  # acts only on a CPU-only machine, before JAX starts
  import jax
  if not args.float32:
    jax.config.update("jax_enable_x64", True)
  from capjax.mjx.experiment import measure_throughput

  host = machine()
  print(host, flush=True)
  args.out.mkdir(parents=True, exist_ok=True)
  command = "python scripts/bench_mjx.py " + " ".join(sys.argv[1:] if argv is None else argv)
  rows = []
  for scene in args.scenes:
    for b in args.batches:
      t0 = time.perf_counter()
      r = measure_throughput(scene, batch=b, n_steps=args.steps, record_every=args.record_every,
                             repeats=args.repeats)
      r["device"] = str(jax.devices()[0].device_kind)
      rows.append(r)
      print(f"{scene} batch {b}: {json.dumps(r)} ({time.perf_counter() - t0:.0f} s)", flush=True)
      # Written after every row: a run cut short keeps what it measured.
      (args.out / "bench_mjx.json").write_text(json.dumps({"machine": host, "command": command, "rows": rows},
                                                          indent=1))
      (args.out / "bench_mjx.md").write_text(table(rows, command, host) + "\n")
  print(table(rows, command, host))


if __name__ == "__main__":
  main()
