"""How often the controller's QP polish succeeds mid-run, with and without ``QPSettings.polish_bound_tol``.

  python scripts/polish_check.py out/paper/2_coplanar.checkpoint.npz --scene flat --lanes 64 --steps 50

Takes ``--lanes`` running trials of a paused ``paper_experiment.py`` run (its
checkpoint: the trials' whole carry, warm starts included, as the device left
them), and advances copies of them ``--steps`` control steps with the run's QP
stages, once per value of ``--bound-tol``. Prints per value: ADMM iterations
per step (mean, and the share of QPs that needed more than the second stage's
budget, which on the device each go through the small late stage), the share
of QPs that ended polished, the wall time per step on this machine, and how
far the trials' states drift apart from the first value's after the last
step (where the polish succeeds it replaces an ADMM iterate by the exact
optimum).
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

from _common import machine, qp_stages  # noqa: E402


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("checkpoint", type=Path)
  p.add_argument("--scene", default="flat")
  p.add_argument("--lanes", type=int, default=64)
  p.add_argument("--steps", type=int, default=50)
  p.add_argument("--bound-tol", type=float, nargs="+", default=[0.0, 1e-3])
  p.add_argument("--qp-stages", type=qp_stages, default=((0, 1.0), (50, 0.25), (450, 0.03)),
                 help="the run's stages (default: those of the session-16 device run)")
  args = p.parse_args(argv)
  import jax
  jax.config.update("jax_enable_x64", True)
  import jax.numpy as jnp
  from mujoco import mjx

  from capjax.balance import controller as ctl
  from capjax.balance import experiment as ex
  from capjax.balance import simulate as sim
  from capjax.mjx.scenes import load_scene

  print(machine(), flush=True)
  model = load_scene(args.scene)
  robot = ex.robot_for(model, args.scene)
  mx = mjx.put_model(model)
  template = mjx.make_data(mx)
  base = sim.Settings(qp_stages=tuple(args.qp_stages), chunk=1)
  zeros = lambda B, k: jnp.zeros((B, k), jnp.float64)
  with np.load(args.checkpoint) as f:
    lanes, lane_state, lane_variant = sim.checkpoint_trials(
        f, lambda B: sim.start(mx, template, robot, zeros(B, model.nq), zeros(B, model.nv), base))
  running = np.nonzero(lane_state >= 0)[0][:args.lanes]
  lanes = jax.tree_util.tree_map(lambda a: a[running], lanes)
  variants = lane_variant[running]
  params = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[ctl.VARIANTS[int(v)].params() for v in variants])
  second = args.qp_stages[1][0] if len(args.qp_stages) > 1 else 0
  first_states = None
  print(f"{running.size} running lanes of {args.checkpoint} (controllers {np.bincount(variants).tolist()}), "
        f"{args.steps} steps each; stages {args.qp_stages}", flush=True)
  for tol in args.bound_tol:
    settings = base._replace(qp=base.qp._replace(polish_bound_tol=tol))
    trial = lanes
    advance = sim.make_advance(mx, robot, settings)
    its, polished, seconds = [], [], []
    for k in range(args.steps):
      live = np.asarray(trial.outcome) == sim.Outcome.RUNNING
      t0 = time.perf_counter()
      trial = jax.block_until_ready(advance(trial, params))
      if k:  # the first call compiles
        seconds.append(time.perf_counter() - t0)
      its.append(np.asarray(trial.warm.iterations)[live])
      polished.append(np.asarray(trial.warm.polished)[live])
    its, polished = np.concatenate(its), np.concatenate(polished)
    states = np.concatenate([np.asarray(trial.qpos), np.asarray(trial.qvel)], axis=1)
    lane = None if first_states is None else np.max(np.abs(states - first_states), axis=1)
    drift = "-" if lane is None else f"{lane.max():.2e} (median lane {np.median(lane):.2e})"
    first_states = states if first_states is None else first_states
    print(f"polish_bound_tol {tol:g}: ADMM iterations per step {its.mean():.1f} (over {second}: "
          f"{100 * np.mean(its > second):.1f}%), polished {100 * polished.mean():.1f}%, "
          f"{1e3 * np.median(seconds):.0f} ms per step, max |state - first value's| after the last step {drift}",
          flush=True)


if __name__ == "__main__":
  main()
