#!/usr/bin/env python
"""Study 3: where to put a hand on a wall, by optax, confirmed by a grid search without gradients.

The scene (:func:`capjax.studies.hand_on_wall`): two flat feet, the CoM at
0.9 m, a vertical wall 0.45 m to the right (``y = -0.45``), and ``--pushes``
CoM velocities sampled once (0.3 to 1.2 m/s horizontally, within 1 rad of the
direction of the wall, +-0.2 m/s vertically). The parameter is the hand's
position on the wall, ``p = (x along the wall, z height)`` in the box
``[-0.5, 0.5] x [0.3, 1.6]`` m; the objective is the mean of the margins
clipped at ``--clip`` m/s^2 (:func:`capjax.studies.contact_objective`).
:func:`capjax.studies.optimize_contact` runs projected Adam from the start
``--start``; :func:`capjax.studies.grid_search_contact` evaluates the
objective on a ``--grid`` x ``--grid`` grid of the box. It prints the start,
the optimum and the grid optimum (objective, fraction of capturable pushes),
the feet-only reference, the evaluation counts and times, with the machine.
The figure (``optimize_contact.png`` in ``--out``) shows the grid's objective
with the optimizer's path, and the objective along the steps.

  python scripts/study_optimize_contact.py
  python scripts/study_optimize_contact.py --pushes 16 --grid 11 --out /tmp/figs
"""

from __future__ import annotations

import argparse
import sys

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from _common import add_study_args, save_figure, start_study, timed  # noqa: E402  (scripts/ is on sys.path when run as a script)
import capjax  # noqa: E402
from capjax import studies  # noqa: E402


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--pushes", type=int, default=64, help="CoM velocities in the objective")
  ap.add_argument("--steps", type=int, default=60, help="Adam steps")
  ap.add_argument("--lr", type=float, default=0.05, help="Adam's initial learning rate [m]")
  ap.add_argument("--clip", type=float, default=10.0, help="margins clipped at this [m/s^2]")
  ap.add_argument("--grid", type=int, default=41, help="grid points per axis of the check")
  ap.add_argument("--start", type=float, nargs=2, default=(-0.25, 0.625), help="start (x, z) [m]")
  add_study_args(ap, seed=0)
  args = ap.parse_args(argv)
  out = start_study(args, argv)
  problem = studies.hand_on_wall(jax.random.PRNGKey(args.seed), n_pushes=args.pushes)
  print(f"{args.pushes} pushes, objective mean(min(margin, {args.clip:g})), box x in "
        f"[{float(problem.lower[0]):g}, {float(problem.upper[0]):g}] m, z in [{float(problem.lower[1]):g}, "
        f"{float(problem.upper[1]):g}] m, float64")
  feet = capjax.capturability(problem.com, problem.pushes, problem.feet)
  print(f"feet only (no hand): objective {float(jnp.mean(jnp.minimum(feet.margin, args.clip))):.4f}, capturable "
        f"{100 * float(jnp.mean(feet.capturable)):.1f}% of the pushes")

  run = lambda: studies.optimize_contact(problem, jnp.asarray(args.start), n_steps=args.steps, learning_rate=args.lr,
                                         margin_clip=args.clip)
  res, t1 = timed(run)
  res, t2 = timed(run)
  grid, g1 = timed(lambda: studies.grid_search_contact(problem, n=args.grid, margin_clip=args.clip))
  grid, g2 = timed(lambda: studies.grid_search_contact(problem, n=args.grid, margin_clip=args.clip))
  p0, p, pg = np.asarray(res.p0), np.asarray(res.p), np.asarray(grid.p)
  spacing = (np.asarray(problem.upper) - np.asarray(problem.lower)) / (args.grid - 1)
  print(f"\nstart      p0 = ({p0[0]:+.4f}, {p0[1]:.4f}) m: objective {float(res.value0):.4f}, capturable "
        f"{100 * float(res.capturable0):.1f}%")
  print(f"optax      p  = ({p[0]:+.4f}, {p[1]:.4f}) m: objective {float(res.value):.4f}, capturable "
        f"{100 * float(res.capturable):.1f}%  (gain {float(res.value - res.value0):+.4f}; converged "
        f"{bool(res.converged)}, {int(res.n_steps)} steps)")
  print(f"grid       p  = ({pg[0]:+.4f}, {pg[1]:.4f}) m: objective {float(grid.value):.4f}  ({args.grid} x "
        f"{args.grid} points, spacing {spacing[0]:.4f} x {spacing[1]:.4f} m)")
  print(f"optax - grid: distance {np.linalg.norm(p - pg):.4f} m (in grid spacings: {np.abs(p - pg) / spacing}), "
        f"objective {float(res.value - grid.value):+.5f}")
  print(f"evaluations (capturability states): optax {int(res.n_evals)} (each with 2 forward tangents), grid "
        f"{int(grid.n_evals)}; time: optax first {t1:.1f} s / warm {t2:.2f} s, grid first {g1:.1f} s / warm "
        f"{g2:.2f} s")

  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(1, 2, figsize=(12, 4.8), gridspec_kw=dict(width_ratios=[1.2, 1]))
  a = ax[0]
  xs, zs = np.asarray(grid.xs), np.asarray(grid.zs)
  im = a.pcolormesh(xs, zs, np.asarray(grid.values), shading="nearest", cmap="viridis")
  fig.colorbar(im, ax=a, label=f"mean min(margin, {args.clip:g})")
  hp = np.asarray(res.history_p)
  a.plot(hp[:, 0], hp[:, 1], "w.-", lw=1, ms=3, label="optax path")
  a.plot(*p0, "wo", ms=7, label="start")
  a.plot(*p, "r*", ms=14, label=f"optax: {float(res.value):.3f}")
  a.plot(*pg, "x", color="orange", ms=11, mew=2, label=f"grid: {float(grid.value):.3f}")
  a.set_xlabel("hand x along the wall [m]")
  a.set_ylabel("hand height z [m]")
  a.set_title(f"objective on the {args.grid} x {args.grid} grid (no gradients)")
  a.legend(fontsize=8, loc="lower right")
  a = ax[1]
  a.plot(np.asarray(res.history_value), label="optax iterate")
  a.axhline(float(grid.value), color="orange", ls="--", label="grid optimum")
  a.axhline(float(jnp.mean(jnp.minimum(feet.margin, args.clip))), color="gray", ls=":", label="feet only")
  a.set_xlabel("Adam step")
  a.set_ylabel("objective")
  a.set_title(f"{args.pushes} pushes; capturable {100 * float(res.capturable0):.0f}% -> "
              f"{100 * float(res.capturable):.0f}%")
  a.legend(fontsize=8)
  save_figure(fig, out / "optimize_contact.png", "optimize_contact: a hand on a wall")
  return 0


if __name__ == "__main__":
  sys.exit(main())
