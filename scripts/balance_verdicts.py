"""The balance controller's verdicts under both QP solvers (active set and ADMM) on the same trials.

  python scripts/balance_verdicts.py --scene flat --n 256

Runs the standard controller (``VARIANTS[0]``) from the same pushed states with
``Settings.qp_solver="active_set"`` and ``"admm"``, and prints how often the
verdict (fall or recovery) agrees, the outcome pairs, and each trial where the
verdict differs (its outcomes, steps and time under each solver). An ADMM
``UNSOLVED`` (its budget spent on 50 steps in a row: a fall) that becomes
``INFEASIBLE`` is the same verdict.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _common import machine  # noqa: E402


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--scene", default="flat")
  p.add_argument("--n", type=int, default=256)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--states", type=Path, default=None, help="an initial_<scene>.npz to take the first --n states of")
  p.add_argument("--max-time", type=float, default=3.0)
  p.add_argument("--workers", type=int, default=None, help="sampling processes")
  args = p.parse_args(argv)
  import jax
  jax.config.update("jax_enable_x64", True)
  from capjax.balance import experiment as ex
  from capjax.balance import sampling
  from capjax.balance import simulate as sim
  from capjax.mjx.scenes import load_scene

  print(machine(), flush=True)
  if args.states:
    states = sampling.take_states(sampling.load_initial_states(args.states), slice(0, args.n))
  else:
    states = sampling.sample_initial_states(args.scene, args.n, seed=args.seed, workers=args.workers)
  model = load_scene(args.scene)
  robot = ex.robot_for(model, args.scene)
  runs = {}
  for solver in ("active_set", "admm"):
    t0 = time.perf_counter()
    runs[solver] = sim.run_trials(model, robot, states.qpos, states.qvel,
                                  settings=sim.Settings(max_time=args.max_time, qp_solver=solver))
    r = runs[solver]
    print(f"{solver}: {time.perf_counter() - t0:.0f} s, {int(r.steps.sum())} trial-steps, outcomes "
          + ", ".join(f"{o.name} {int(np.sum(r.outcome == o))}" for o in sim.Outcome if o), flush=True)
  a, b = runs["active_set"], runs["admm"]
  fell = lambda r: r.outcome != sim.Outcome.RECOVERED
  same = fell(a) == fell(b)
  print(f"\n{args.scene}, {args.n} trials: the same verdict on {int(same.sum())} ({100 * same.mean():.1f}%)")
  pairs = {}
  for x, y in zip(a.outcome, b.outcome):
    key = (sim.Outcome(x).name, sim.Outcome(y).name)
    pairs[key] = pairs.get(key, 0) + 1
  print("outcome pairs (active_set, admm): " + ", ".join(f"{k[0]}/{k[1]} {v}" for k, v in sorted(pairs.items())))
  for i in np.flatnonzero(~same):
    print(f"  differs: trial {i}: active_set {sim.Outcome(a.outcome[i]).name} after {a.steps[i]} steps "
          f"({a.time[i]:.3f} s); admm {sim.Outcome(b.outcome[i]).name} after {b.steps[i]} steps "
          f"({b.unsolved[i]} capped QPs); CoM speed {np.linalg.norm(states.com_vel[i]):.3f} m/s")


if __name__ == "__main__":
  main()
