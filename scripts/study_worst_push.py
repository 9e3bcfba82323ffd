#!/usr/bin/env python
"""Study 2: the worst push, by optax over directions, against a dense sampling of directions.

For ``--per-setting`` states of each setting (2 coplanar, 2, 3, 4 contacts;
``random_multi_contact``, keeping states capturable at their own velocity),
:func:`capjax.studies.worst_push` minimizes the max-push distance ``s*(d)``
over unit directions ``d`` (3-D pushes on the sphere; ``--horizontal`` for
``d_z = 0``): ``--starts`` Fibonacci-lattice starts, ``--steps`` Adam steps
each, the gradient of ``s*`` from the implicit function theorem. The check:
``s*`` by :func:`capjax.studies.max_push` on ``--dense`` Fibonacci directions
per state (no gradients). It prints, per state, the optimizer's answer, the
dense minimum, their gap, the best start before optimizing, and the
evaluation counts (calls of the capturability function) of both; then a
summary, with the machine. The figure (``worst_push.png`` in ``--out``) maps
``s*(d)`` over the sphere for one state with the optimizer's paths, and the
gap to the dense minimum along the steps.

  python scripts/study_worst_push.py                      # 6 states per setting, 2000 directions
  python scripts/study_worst_push.py --per-setting 2 --dense 500 --out /tmp/figs
"""

from __future__ import annotations

import argparse
import sys

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from _common import add_study_args, save_figure, start_study, timed  # noqa: E402  (scripts/ is on sys.path when run as a script)
import capjax  # noqa: E402
from capjax import studies  # noqa: E402
from capjax.studies import PushStatus  # noqa: E402

SETTINGS = {"2c": (2, True), "2": (2, False), "3": (3, False), "4": (4, False)}  # name -> (n_contacts, coplanar)


def capturable_states(key, k, nc, coplanar):
  """``k`` random states of a setting that are capturable at their own velocity."""
  state = capjax.scenarios.random_multi_contact(key, 6 * k, nc, coplanar=coplanar)
  ok = np.nonzero(np.asarray(capjax.capturability(state).capturable))[0]
  if len(ok) < k:
    raise RuntimeError(f"only {len(ok)} of {6 * k} states capturable; raise the pool")
  return jax.tree_util.tree_map(lambda x: x[ok[:k]], state)


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--per-setting", type=int, default=6, help="states per contact setting")
  ap.add_argument("--starts", type=int, default=8, help="optimizer starts per state")
  ap.add_argument("--steps", type=int, default=30, help="Adam steps per start")
  ap.add_argument("--lr", type=float, default=0.1, help="Adam's initial learning rate")
  ap.add_argument("--dense", type=int, default=2000, help="directions of the dense check")
  ap.add_argument("--horizontal", action="store_true", help="horizontal pushes only (d_z = 0)")
  ap.add_argument("--tol", type=float, default=1e-6, help="max_push tolerance [m/s]")
  add_study_args(ap, seed=1)
  args = ap.parse_args(argv)
  out = start_study(args, argv)
  kind = "horizontal pushes (d_z = 0)" if args.horizontal else "3-D pushes (the whole sphere)"
  dense = studies.circle_directions(args.dense) if args.horizontal else studies.fibonacci_sphere(args.dense)
  print(f"{kind}; worst_push: {args.starts} starts x {args.steps} Adam steps (lr {args.lr:g}, cosine decay); "
        f"dense check: {args.dense} lattice directions; tol {args.tol:g} m/s, float64")
  key = jax.random.PRNGKey(args.seed)
  rows, keep = [], None
  for name, (nc, coplanar) in SETTINGS.items():
    key, ks = jax.random.split(key)
    state = capturable_states(ks, args.per_setting, nc, coplanar)
    run = lambda: studies.worst_push(state, n_starts=args.starts, n_steps=args.steps, learning_rate=args.lr,
                                     horizontal=args.horizontal, tol=args.tol)
    w, t1 = timed(run)
    w, t2 = timed(run)
    many = jax.tree_util.tree_map(lambda x: x[:, None], state)
    dres, td1 = timed(lambda: studies.max_push(many, dense[None], tol=args.tol))
    dres, td2 = timed(lambda: studies.max_push(many, dense[None], tol=args.tol))
    st = np.asarray(dres.status)
    s_dense = np.where(st == PushStatus.CONVERGED, np.asarray(dres.s), np.where(st == PushStatus.AT_CAP, 20.0, np.inf))
    print(f"\n== setting {name} ({nc} contacts{', coplanar' if coplanar else ''}): worst_push first call {t1:.1f} s, "
          f"warm {t2:.2f} s; dense first {td1:.1f} s, warm {td2:.2f} s")
    print("   state  worst_push   dense min   gap [m/s]  best start  angle to dense argmin  evals (optimizer | dense)")
    for j in range(args.per_setting):
      k = int(np.argmin(s_dense[j]))
      ang = np.degrees(np.arccos(np.clip(np.dot(np.asarray(w.direction[j]), np.asarray(dense[k])), -1, 1)))
      row = dict(setting=name, s=float(w.s[j]), dense=float(s_dense[j, k]), start=float(w.history[0, j]),
                 e_w=int(w.n_evals[j]), e_d=int(np.asarray(dres.n_evals)[j].sum()), ang=ang,
                 status=PushStatus(int(w.status[j])).name, n_grad=int(w.n_grad[j]),
                 hist=np.asarray(w.history[:, j]), t=(t2, td2))
      rows.append(row)
      print(f"   {j:5d}  {row['s']:10.5f}  {row['dense']:10.5f}  {row['s'] - row['dense']:+10.5f}  {row['start']:10.5f}"
            f"  {ang:20.1f}  {row['e_w']:6d} | {row['e_d']:7d}   ({row['status']}, exact gradients {row['n_grad']}"
            f"/{args.starts * args.steps})")
    if keep is None:
      keep = dict(state=jax.tree_util.tree_map(lambda x: x[:1], state), w=w, s_dense=s_dense[0], name=name)

  gap = np.array([r["s"] - r["dense"] for r in rows])
  rel = gap / np.array([r["dense"] for r in rows])
  start_gap = np.array([r["start"] - r["dense"] for r in rows])
  e_w = np.array([r["e_w"] for r in rows])
  e_d = np.array([r["e_d"] for r in rows])
  print(f"\n== {len(rows)} states: worst_push - dense min: mean {gap.mean():+.5f}, min {gap.min():+.5f}, "
        f"max {gap.max():+.5f} m/s (relative: mean {100 * rel.mean():+.3f}%, max {100 * rel.max():+.3f}%)")
  print(f"   worst_push <= dense min + 1e-4 m/s: {int(np.sum(gap <= 1e-4))}/{len(rows)}; below it (found a "
        f"direction between the lattice points): {int(np.sum(gap < 0))}/{len(rows)}")
  print(f"   best of the {args.starts} starts before optimizing - dense min: mean {start_gap.mean():+.4f}, "
        f"max {start_gap.max():+.4f} m/s")
  print(f"   evaluations per state: worst_push mean {e_w.mean():.0f} ({args.starts} x {args.steps} searches), "
        f"dense mean {e_d.mean():.0f} ({args.dense} searches); ratio {e_d.mean() / e_w.mean():.1f}x")
  print(f"   warm wall time in all: worst_push {sum(r['t'][0] for r in rows[::args.per_setting]):.1f} s, dense "
        f"{sum(r['t'][1] for r in rows[::args.per_setting]):.1f} s")

  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(1, 2, figsize=(13, 4.8))
  a = ax[0]
  dd = np.asarray(dense)
  az, el = np.degrees(np.arctan2(dd[:, 1], dd[:, 0])), np.degrees(np.arcsin(np.clip(dd[:, 2], -1, 1)))
  s0 = keep["s_dense"]
  fin = np.isfinite(s0)
  from matplotlib.colors import LogNorm
  sc = a.scatter(az[fin], el[fin], c=s0[fin], s=9, cmap="viridis", norm=LogNorm())
  fig.colorbar(sc, ax=a, label="max push s*(d) [m/s] (log scale)")
  path = np.asarray(keep["w"].path[:, 0])  # (steps, starts, 3)
  for k in range(path.shape[1]):
    p = path[:, k]
    # Paths that cross azimuth +-180 deg are cut there rather than drawn across the map.
    paz, pel = np.degrees(np.arctan2(p[:, 1], p[:, 0])), np.degrees(np.arcsin(np.clip(p[:, 2], -1, 1)))
    paz = np.where(np.abs(np.diff(paz, prepend=paz[0])) > 180, np.nan, paz)
    a.plot(paz, pel, "-", color="magenta", lw=1.2)
    a.plot(paz[0], pel[0], "o", color="magenta", ms=4)
  b = np.asarray(keep["w"].direction[0])
  a.plot(np.degrees(np.arctan2(b[1], b[0])), np.degrees(np.arcsin(b[2])), "r*", ms=14,
         label=f"worst_push: {float(keep['w'].s[0]):.4f} m/s")
  k = int(np.argmin(s0))
  a.plot(az[k], el[k], "x", color="orange", ms=10, mew=2, label=f"dense min: {s0[k]:.4f} m/s")
  a.set_xlabel("azimuth of d [deg]")
  a.set_ylabel("elevation of d [deg]")
  a.set_title(f"one state ({keep['name']} contacts): s*(d) on {args.dense} directions; Adam paths", fontsize=10)
  a.legend(fontsize=8, loc="lower left")
  a = ax[1]
  for r in rows:
    a.semilogy(np.arange(1, args.steps + 1), np.maximum(r["hist"] - r["dense"], 0) + 1e-6, lw=0.8)
  a.set_xlabel("Adam step")
  a.set_ylabel("best so far - dense min [m/s] (+1e-6)")
  a.set_title(f"{len(rows)} states, {args.starts} starts each (at or below the dense min: 1e-6)", fontsize=10)
  save_figure(fig, out / ("worst_push_horizontal.png" if args.horizontal else "worst_push.png"),
              f"worst_push ({kind})")
  return 0


if __name__ == "__main__":
  sys.exit(main())
