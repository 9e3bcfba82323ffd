#!/usr/bin/env python
"""Study 1: the largest push along a direction, safeguarded Newton against bisection.

For ``--n`` random states (``capjax.scenarios.random_multi_contact``, split evenly
over the four settings: 2 coplanar, 2, 3 and 4 contacts) and one random unit
direction each, :func:`capjax.studies.max_push` (safeguarded Newton on
``g = f |f|``, ``f(s) = margin(com_vel + s d)``) and :func:`capjax.studies.bisection`
search the largest velocity change ``s`` that keeps the state capturable, from
the same doubling bracket, to ``hi - lo <= --tol``. It prints, per setting and
overall: the search statuses, the agreement of the two answers (``|s_N - s_B| <=
tol``), the labels of both answers checked with ``capjax.capturability``
directly (capturable at ``s``, not at ``s + 2 tol``), the evaluations per state
(calls of the capturability function, the one at ``s = 0`` included; a Newton
evaluation is a ``jax.jvp`` of it), the batched loop's iterations and the wall
times (first call with compilation, then a warm call). The figure
(``max_push.png`` in ``--out``) shows the margin across a C3_1 / C1 crossing
with Newton's points, and the evaluation counts.

  python scripts/study_max_push.py                          # 10,000 states, float64
  python scripts/study_max_push.py --n 400 --out /tmp/figs   # a quick look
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
from capjax import Status, studies  # noqa: E402
from capjax.studies import PushStatus  # noqa: E402

SETTINGS = {"2c": (2, True), "2": (2, False), "3": (3, False), "4": (4, False)}  # name -> (n_contacts, coplanar)


def labels(state, d, s, tol):
  """Capturable at ``s`` and at ``s + 2 tol``, from the engine directly (one batch)."""
  v = jnp.concatenate([state.com_vel + s[:, None] * d, state.com_vel + (s + 2 * tol)[:, None] * d])
  two = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, x]), state)
  lab = np.asarray(capjax.capturability(two.com, v, two.contacts).capturable)
  n = len(s)
  return lab[:n], lab[n:]


def stats(x) -> str:
  x = np.asarray(x)
  if x.size == 0:
    return "n/a"
  return f"mean {x.mean():5.2f}  median {np.median(x):4.0f}  p90 {np.quantile(x, 0.9):4.0f}  max {x.max():3d}"


def trace(state, d, i, tol, max_evals):
  """The points one state's Newton search evaluated, in order (reruns with max_steps = 1, 2, ...)."""
  one = jax.tree_util.tree_map(lambda x: x[i:i + 1], state)
  pts, prev = [], None
  for m in range(1, max_evals + 1):
    r = studies.max_push(one, d[i:i + 1], tol=tol, max_steps=m)
    lo, hi = float(r.lo[0]), float(r.hi[0])
    if prev is not None:
      pts.append(lo if lo != prev[0] else hi)
    else:
      pts.append(0.0)
    prev = (lo, hi)
    if bool(r.converged[0]):
      break
  return np.array(pts)


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("--n", type=int, default=10_000, help="states in all, split over the 4 settings")
  ap.add_argument("--tol", type=float, default=1e-6, help="bracket width to stop at [m/s]")
  ap.add_argument("--s-cap", type=float, default=20.0, help="largest push tried [m/s]")
  add_study_args(ap, seed=0)
  args = ap.parse_args(argv)
  out = start_study(args, argv)
  print(f"tol {args.tol:g} m/s, s_cap {args.s_cap:g} m/s, float64; evaluations = capturability calls per state "
        "(the one at s = 0 included)")
  per = args.n // len(SETTINGS)
  key = jax.random.PRNGKey(args.seed)
  rows, keep = [], {}
  for name, (nc, coplanar) in SETTINGS.items():
    key, ks, kd = jax.random.split(key, 3)
    state, t_gen = timed(lambda: capjax.scenarios.random_multi_contact(ks, per, nc, coplanar=coplanar))
    d = jax.random.normal(kd, (per, 3))
    d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    newton, t_n1 = timed(lambda: studies.max_push(state, d, tol=args.tol, s_cap=args.s_cap))
    newton, t_n2 = timed(lambda: studies.max_push(state, d, tol=args.tol, s_cap=args.s_cap))
    bis, t_b1 = timed(lambda: studies.bisection(state, d, tol=args.tol, s_cap=args.s_cap))
    bis, t_b2 = timed(lambda: studies.bisection(state, d, tol=args.tol, s_cap=args.s_cap))
    st_n, st_b = np.asarray(newton.status), np.asarray(bis.status)
    conv = (st_n == PushStatus.CONVERGED) & (st_b == PushStatus.CONVERGED)
    gap = np.abs(np.asarray(newton.s) - np.asarray(bis.s))
    at_n, past_n = labels(state, d, newton.s, args.tol)
    at_b, past_b = labels(state, d, bis.s, args.tol)
    ok_n, ok_b = (at_n & ~past_n)[conv], (at_b & ~past_b)[conv]
    e_n, e_b = np.asarray(newton.n_evals), np.asarray(bis.n_evals)
    row = dict(setting=name, n=per, gen=t_gen, counts={s.name: int(np.sum(st_n == s)) for s in PushStatus},
               same_status=float(np.mean(st_n == st_b)), conv=int(conv.sum()), agree=int(np.sum(gap[conv] <= args.tol)),
               ok_n=int(ok_n.sum()), ok_b=int(ok_b.sum()), e_n=e_n, e_b=e_b, conv_mask=conv,
               it_n=int(newton.n_iterations), it_b=int(bis.n_iterations), t=(t_n1, t_n2, t_b1, t_b2),
               newton_steps=np.asarray(newton.n_newton)[conv])
    # The pairs that differ: which statuses bound them, and are both answers label changes?
    diff = np.nonzero(conv & (gap > args.tol))[0]
    row["diff"] = [(int(i), float(newton.s[i]), float(bis.s[i]), Status(int(newton.status_lo[i])).name,
                    Status(int(newton.status_hi[i])).name, bool(at_n[i] & ~past_n[i]), bool(at_b[i] & ~past_b[i]))
                   for i in diff]
    rows.append(row)
    if name == "2":
      keep = dict(state=state, d=d, newton=newton)
    c = row["counts"]
    print(f"\n== setting {name} ({nc} contacts{', coplanar' if coplanar else ''}): {per} states "
          f"(sampled in {t_gen:.1f} s)")
    print(f"   search status: converged {c['CONVERGED']}, not capturable at s=0 {c['NOT_CAPTURABLE']}, "
          f"capturable up to s_cap {c['AT_CAP']}, max steps {c['MAX_STEPS']}; same status in both: "
          f"{100 * row['same_status']:.2f}%")
    print(f"   converged in both: {row['conv']}; |s_newton - s_bisection| <= tol: {row['agree']} "
          f"({100 * row['agree'] / max(row['conv'], 1):.2f}%)")
    print(f"   labels checked by the engine (capturable at s, not at s + 2 tol): newton {row['ok_n']}/{row['conv']}, "
          f"bisection {row['ok_b']}/{row['conv']}")
    for i, sn, sb, lo, hi, vn, vb in row["diff"]:
      print(f"     differ: state {i}: newton {sn:.7f}, bisection {sb:.7f} m/s; newton's bracket {lo} | {hi}; "
            f"valid label change: newton {vn}, bisection {vb}")
    print(f"   evaluations per converged state: newton    {stats(e_n[conv])}")
    print(f"                                    bisection {stats(e_b[conv])}")
    print(f"   evaluations, all {per} states: newton {e_n.sum()} (mean {e_n.mean():.2f}), bisection {e_b.sum()} "
          f"(mean {e_b.mean():.2f}); Newton steps per converged state {row['newton_steps'].mean():.2f}")
    print(f"   batched loop iterations: newton {row['it_n']}, bisection {row['it_b']}; wall time: newton first "
          f"{t_n1:.1f} s / warm {t_n2:.2f} s, bisection first {t_b1:.1f} s / warm {t_b2:.2f} s")

  conv = np.concatenate([r["conv_mask"] for r in rows])
  e_n = np.concatenate([r["e_n"] for r in rows])
  e_b = np.concatenate([r["e_b"] for r in rows])
  n_conv = int(conv.sum())
  agree = sum(r["agree"] for r in rows)
  print(f"\n== all {len(conv)} states: converged in both {n_conv}; agree to tol {agree} "
        f"({100 * agree / max(n_conv, 1):.2f}%); labels valid: newton {sum(r['ok_n'] for r in rows)}, "
        f"bisection {sum(r['ok_b'] for r in rows)}")
  print(f"   evaluations per converged state: newton {e_n[conv].mean():.2f}, bisection {e_b[conv].mean():.2f} "
        f"(ratio {e_b[conv].mean() / e_n[conv].mean():.2f}x)")
  print(f"   evaluations in all: newton {e_n.sum()}, bisection {e_b.sum()} (ratio {e_b.sum() / e_n.sum():.2f}x)")
  print(f"   warm wall time in all: newton {sum(r['t'][1] for r in rows):.1f} s, bisection "
        f"{sum(r['t'][3] for r in rows):.1f} s")

  # The figure: the margin across one C3_1 / C1 crossing, and the counts.
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  state, d, newton = keep["state"], keep["d"], keep["newton"]
  # The first clean crossing, not too close to s = 0, for the left panels.
  cand = np.nonzero(np.asarray(newton.converged) & (np.asarray(newton.status_lo) == Status.C3_1)
                    & (np.asarray(newton.status_hi) == Status.C1) & (np.asarray(newton.s) > 0.3))[0]
  fig, axs = plt.subplots(2, 2, figsize=(12, 8))
  ax = axs.ravel()
  if len(cand):
    i = int(cand[0])
    s_star = float(newton.s[i])
    pts = trace(state, d, i, args.tol, int(newton.n_evals[i]))
    margin_at = lambda ss: np.asarray(capjax.capturability(
        jnp.repeat(state.com[i:i + 1], len(ss), 0), state.com_vel[i] + jnp.asarray(ss)[:, None] * d[i],
        jax.tree_util.tree_map(lambda x: jnp.repeat(x[i:i + 1], len(ss), 0), state.contacts)).margin)
    ss = np.linspace(0.0, 1.4 * s_star, 400)
    a = ax[0]
    a.plot(ss, margin_at(ss), label="margin f(s)")
    a.axhline(0, color="k", lw=0.5)
    a.axvline(s_star, color="gray", ls="--", lw=0.8, label=f"s* = {s_star:.6f} m/s")
    a.plot(pts, margin_at(pts), "kx", label=f"Newton's evaluations ({len(pts)})")
    for k, (x, y) in enumerate(zip(pts, margin_at(pts))):
      if k < 3:
        a.annotate(str(k), (x, y), textcoords="offset points", xytext=(3, 4), fontsize=8)
    a.set_xlabel("push s along d [m/s]")
    a.set_ylabel("margin: m/s^2 (capturable) | m/s (not)")
    a.set_title("one push direction, a C3_1 -> C1 crossing")
    a.legend(fontsize=8)
    a = ax[1]
    w = 0.05 * s_star
    zz = np.linspace(s_star - w, s_star + w, 801)
    fz = margin_at(zz)
    a.plot(zz - s_star, fz, label="f (like +-sqrt|s - s*|)")
    a.plot(zz - s_star, fz * np.abs(fz), label="g = f |f| (smooth per side): Newton's function")
    a.axhline(0, color="k", lw=0.5)
    a.set_xlabel("s - s* [m/s]")
    a.set_title("zoom on the crossing")
    a.legend(fontsize=8)
  a = ax[2]
  bins = np.arange(0, max(e_b[conv].max(), e_n[conv].max()) + 2) - 0.5
  a.hist(e_n[conv], bins=bins, alpha=0.7, label=f"safeguarded Newton (mean {e_n[conv].mean():.1f})")
  a.hist(e_b[conv], bins=bins, alpha=0.7, label=f"bisection (mean {e_b[conv].mean():.1f})")
  a.set_xlabel("capturability evaluations per state")
  a.set_ylabel("states")
  a.set_title(f"{n_conv} converged states, tol {args.tol:g} m/s")
  a.legend(fontsize=8)
  a = ax[3]
  x = np.arange(len(rows))
  a.bar(x - 0.2, [r["e_n"][r["conv_mask"]].mean() for r in rows], 0.4, label="Newton")
  a.bar(x + 0.2, [r["e_b"][r["conv_mask"]].mean() for r in rows], 0.4, label="bisection")
  a.set_xticks(x, [f"{r['setting']} contacts" for r in rows])
  a.set_ylabel("mean evaluations per converged state")
  a.legend(fontsize=8)
  save_figure(fig, out / "max_push.png", f"max_push: {len(conv)} states")
  return 0


if __name__ == "__main__":
  sys.exit(main())
