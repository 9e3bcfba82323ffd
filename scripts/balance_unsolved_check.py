"""Are the trials that end ``UNSOLVED`` falls? Clarabel on the QP where each one stopped.

  python scripts/balance_unsolved_check.py --scene flat --n 48
  python scripts/balance_unsolved_check.py --scene flat --n 48 --qp-stages 0:1,150:0.25   # a smaller budget
  python scripts/balance_unsolved_check.py --scene two_hands --states out/states --indices 42 44 80   # given states
  python scripts/balance_unsolved_check.py --scene two_hands --states out/states --indices 42 44 --residuals

Samples pushed states (``capjax.balance.sampling``), runs the standard
controller on them to the end (``capjax.balance.simulate``), rebuilds the
controller's QP at the last state of every trial that ended ``UNSOLVED`` (the
ADMM used its whole budget on ``Settings.max_unsolved`` steps in a row) and asks Clarabel (float64
interior point, ``capjax.reference.qp``) whether it is feasible. Prints the
outcomes and Clarabel's verdicts. ``--residuals`` steps the trials one control
step per call and prints, per state, how far the commands of its capped steps
were from satisfying the QP's constraints (the ADMM iterate's primal residual,
in the problem's units, the largest row): what a longer ``max_unsolved``
would let a trial apply.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _common import machine, qp_stages  # noqa: E402


def capped_summary(capped):
  """``(capped steps, runs of consecutive ones, longest run, median residual, largest residual)`` of one
  trial's ``[(step, primal residual), ...]`` at its capped steps (residuals NaN when there are none)."""
  c = np.asarray(capped, float).reshape(-1, 2)
  if not c.size:
    return 0, 0, 0, float("nan"), float("nan")
  runs = np.split(c[:, 0], np.nonzero(np.diff(c[:, 0]) != 1)[0] + 1)
  return len(c), len(runs), max(len(r) for r in runs), float(np.median(c[:, 1])), float(np.max(c[:, 1]))


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--scene", default="flat")
  p.add_argument("--n", type=int, default=48)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--max-time", type=float, default=3.0)
  p.add_argument("--workers", type=int, default=1)
  p.add_argument("--states", type=Path, help="directory of initial_<scene>.npz to load instead of sampling")
  p.add_argument("--indices", type=int, nargs="+", help="with --states: run these states (default: the first n)")
  p.add_argument("--max-unsolved", type=int, default=None,
                 help="capped QP steps in a row that end a trial (default: capjax.balance.simulate.Settings)")
  p.add_argument("--centroidal-rows", action="store_true",
                 help="give the QP the analysis's 5 centroidal rows (inactive for the standard controller)")
  p.add_argument("--residuals", action="store_true",
                 help="one control step per call; print each state's capped steps and their primal residuals")
  p.add_argument("--qp-stages", type=qp_stages, default=None,
                 help="QP iteration budget per stage, e.g. 0:1,150:0.25 (default: capjax.balance.simulate.Settings)")
  args = p.parse_args(argv)
  if args.indices and not args.states:
    p.error("--indices needs --states")
  import jax
  jax.config.update("jax_enable_x64", True)
  import jax.numpy as jnp
  from mujoco import mjx

  from capjax.balance import controller as ctl
  from capjax.balance.qp import QPStatus as qp_status
  from capjax.balance import experiment as ex
  from capjax.balance import sampling
  from capjax.balance import simulate as sim
  from capjax.mjx.scenes import load_scene
  from capjax.reference.qp import reference_qp

  print(machine(), flush=True)
  t0 = time.perf_counter()
  model = load_scene(args.scene)
  robot = ex.robot_for(model, args.scene)
  if args.states:
    loaded = sampling.load_initial_states(args.states / f"initial_{args.scene}.npz")
    states = sampling.take_states(loaded, np.asarray(args.indices) if args.indices else slice(0, args.n))
  else:
    states = sampling.sample_initial_states(args.scene, args.n, seed=args.seed, workers=args.workers)
  settings = sim.Settings(max_time=args.max_time, qp_stages=args.qp_stages or sim.Settings().qp_stages,
                          centroidal_rows=args.centroidal_rows, qp_solver="admm",  # the ADMM budget's question
                          max_unsolved=args.max_unsolved or sim.Settings().max_unsolved)
  if args.residuals:
    settings = settings._replace(chunk=1)
  program = sim.make_program(model, robot, settings)
  params = ctl.VARIANTS[0].params()
  trial = program.start(jnp.asarray(states.qpos), jnp.asarray(states.qvel))
  capped = [[] for _ in range(trial.outcome.shape[0])]  # per state: (step, primal residual) of its capped steps
  solved_res = np.zeros(trial.outcome.shape[0])
  while np.any(np.asarray(trial.outcome) == sim.Outcome.RUNNING):
    live = np.asarray(trial.outcome) == sim.Outcome.RUNNING
    trial = program.advance(trial, params)
    if args.residuals:
      status, res = np.asarray(trial.warm.status), np.asarray(trial.warm.primal_residual)
      for i in np.nonzero(live)[0]:
        if status[i] == qp_status.MAX_STEPS:
          capped[i].append((int(trial.steps[i]), float(res[i])))
        elif status[i] == qp_status.SOLVED:
          solved_res[i] = max(solved_res[i], res[i])
  outcome = np.asarray(trial.outcome)
  print("outcomes:", {o.name: int(np.sum(outcome == o)) for o in sim.Outcome if o != sim.Outcome.RUNNING}, flush=True)
  if args.indices:
    print("  per state (index: outcome after steps): " + ", ".join(
        f"{s}: {sim.Outcome(int(o)).name} after {int(n)}" for s, o, n in zip(args.indices, outcome, np.asarray(trial.steps))),
        flush=True)
  if args.residuals:
    names = args.indices if args.indices else range(outcome.size)
    for i, name in enumerate(names):
      n, runs, longest, median, largest = capped_summary(capped[i])
      print(f"  state {name}: {sim.Outcome(int(outcome[i])).name}; {n} capped steps in {runs} runs "
            f"(longest {longest}); primal residual on capped steps: "
            + (f"median {median:.3g}, max {largest:.3g}" if n else "-")
            + f"; on solved steps max {solved_res[i]:.3g}", flush=True)
  mx = mjx.put_model(model)
  template = mjx.make_data(mx)
  terms = jax.vmap(lambda q, v: ctl.dynamics_terms(mx, template, robot, q, v))(trial.qpos, trial.qvel)
  qps = jax.vmap(lambda t, q, v, r: ctl.balance_qp(t, q, v, r, robot, params, settings.gains, settings.dt,
                                                        settings.centroidal_rows))(
      terms, trial.qpos, trial.qvel, trial.ref)
  for kind in (sim.Outcome.UNSOLVED, sim.Outcome.INFEASIBLE):
    idx = np.nonzero(outcome == kind)[0]
    each = [reference_qp(*(np.asarray(a[i]) for a in qps)).status for i in idx]
    print(f"{kind.name}: {idx.size} trials; Clarabel on the QP at their last state: "
          f"{dict(collections.Counter(each))}; steps {np.asarray(trial.steps)[idx].tolist()}", flush=True)
    if args.indices:
      print("  per state (index: Clarabel): " + ", ".join(f"{s}: {v}" for s, v in zip(np.asarray(args.indices)[idx], each)),
            flush=True)
  print(f"{time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
  main()
