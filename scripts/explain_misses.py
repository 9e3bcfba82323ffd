"""Why did a margin miss these falls? Reruns them with controllers that drop whole-body limits.

    python scripts/explain_misses.py out/paper/4_contacts.npz --states out/states [--variants ...]

Takes a part saved by ``scripts/paper_experiment.py`` (``<setting>[_from<K>].npz``)
and the initial states it ran (``--states DIR`` with ``initial_<scene>.npz``),
picks its falls (by the best of the three controllers) that capjax labelled
capturable (``margin > 0``: missed detections) and, with ``--false-alarms``,
the recoveries it labelled not capturable, and runs each of them with every
controller of ``--variants`` (names of
:data:`capjax.balance.controller.ANALYSIS_VARIANTS`) alone. A miss that a
controller without, say, torque limits recovers is one that the predictor's
neglect of those limits explains (the paper's Sec. V-D, on whole sets of
states; this script is for the few a small run leaves).

Prints one line per state: its index, capjax's margin and status, and each
variant's outcome, then the count of recoveries per variant.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

DEFAULT_VARIANTS = ("standard", "no_torque_limits", "no_position_limits", "no_limits", "zero_angular_momentum")


def picked(fell, margin, false_alarms: bool = False) -> np.ndarray:
  """Indices of the missed falls (``fell`` and ``margin > 0``), and of the false alarms too if asked."""
  pick = fell & (margin > 0)
  if false_alarms:
    pick |= ~fell & (margin <= 0)
  return np.nonzero(pick)[0]


def parse(argv=None):
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("part", type=Path, help="a saved part of scripts/paper_experiment.py (.npz beside its .json)")
  p.add_argument("--states", type=Path, required=True, help="directory of initial_<scene>.npz")
  p.add_argument("--start", type=int, default=0, help="index of the part's first state (its --start)")
  p.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS))
  p.add_argument("--false-alarms", action="store_true", help="also the recoveries labelled not capturable")
  p.add_argument("--max-time", type=float, default=3.0)
  return p.parse_args(argv)


def main(argv=None):
  args = parse(argv)
  import capjax
  from capjax.balance import controller as ctl
  from capjax.balance import experiment as ex
  from capjax.balance import sampling
  from capjax.balance import simulate as sim
  from capjax.mjx.scenes import load_scene

  r = ex.load_result(args.part)
  scene = ex.SETTINGS[r.setting]
  loaded = sampling.load_initial_states(args.states / f"initial_{scene}.npz")
  n = r.fell.shape[0]
  states = sampling.take_states(loaded, slice(args.start, args.start + n))
  if states.qpos.shape[0] < n:
    raise SystemExit(f"{args.states} holds {loaded.qpos.shape[0]} states of {scene}, the part needs "
                     f"{args.start + n}")
  qpos, qvel = np.asarray(states.qpos), np.asarray(states.qvel)
  margin, status = r.margins["capjax"], r.margins["capjax_status"]
  idx = picked(r.fell, margin, args.false_alarms)
  by_name = {v.name: v for v in ctl.ANALYSIS_VARIANTS}
  unknown = [v for v in args.variants if v not in by_name]
  if unknown:
    raise SystemExit(f"unknown variants {unknown}; known: {list(by_name)}")
  variants = [by_name[v] for v in args.variants]
  print(f"{r.setting}: {n} states, {int(r.fell.sum())} falls; {idx.size} picked", flush=True)
  if not idx.size:
    return
  model = load_scene(scene)
  robot = ex.robot_for(model, scene)
  settings = sim.Settings(max_time=args.max_time, centroidal_rows=True)
  runs = sim.run_variants(model, robot, qpos[idx], qvel[idx], variants, settings,
                          progress=lambda m: print(m, flush=True))
  names = [v.name for v in variants]
  print("\n| state | fell | capjax margin | status | " + " | ".join(names) + " |")
  print("| ---: | --- | ---: | --- |" + " --- |" * len(names))
  for row, i in enumerate(idx):
    cells = [sim.Outcome(int(run.outcome[row])).name for run in runs]
    print(f"| {args.start + i} | {bool(r.fell[i])} | {margin[i]:.3f} | {capjax.Status(int(status[i])).name} | "
          + " | ".join(cells) + " |")
  print("\nrecovered per variant: " + ", ".join(
      f"{v} {int(np.sum(run.outcome == sim.Outcome.RECOVERED))}/{idx.size}" for v, run in zip(names, runs)))


if __name__ == "__main__":
  main()
