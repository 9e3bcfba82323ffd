#!/usr/bin/env python
"""All of capjax's throughput benchmarks in one run, on the machine it runs on: writes ``docs/benchmarks.md``.

One command measures, in this order:

1. **the core engine and the baselines** over batch sizes, contact settings and
   dtypes, with the float64 NumPy/SciPy reference one state at a time
   (``scripts/bench_core.py``, whose options pass through: ``--sizes``,
   ``--contacts``, ``--dtypes``, ``--quick``, ...);
2. **one LP against general LP solvers**: LP (25) at ``alpha = 0``
   (``ddalpha_min``, 6 equality rows, 32 generators of 2 flat feet) solved by
   capjax's dual-simplex tableau (:mod:`capjax.simplex`, vmapped over the batch)
   and, on the same LPs, by SciPy's HiGHS one LP per call, and by qpax (an
   interior-point method, vmapped) where it is installed (not a dependency:
   "not installed" otherwise); optimal values and statuses are compared, not
   just timed;
3. **MJX rollout labelling** against ``mjx.step`` (``scripts/bench_mjx.py``);
4. a **throughput-vs-batch plot** of the core rows (``docs/figures/throughput_vs_batch.png``).

The sections of other scripts after the marker line of ``bench_core.py``
(the optimization log, several devices) are kept.

  python scripts/bench.py --quick                   # minutes: small sizes everywhere
  python scripts/bench.py --no-baselines            # what docs/benchmarks.md holds: 14 min on the 2-core CPU
  python scripts/bench.py                           # also the baselines: longer (a support polygon per state)
  python scripts/bench.py --contacts 2c --dtypes float32 --sizes 1000 1000000 --mjx-batches 4096   # a GPU
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

import bench_core  # noqa: E402
from _common import machine  # noqa: E402

#: (states per measurement, HiGHS calls timed) of the LP section.
LP_FULL, LP_QUICK = (10_000, 300), (1_000, 50)
MJX_FULL, MJX_QUICK = ([256], 100), ([64], 20)


def log(msg: str) -> None:
  print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------
# LP (25) against general LP solvers.
# ---------------------------------------------------------------------------
def lp_data(n: int, seed: int):
  """``(W (n, 6, N), a (n, 6), b0 (n, 6))`` of LP (25) at ``alpha = 0`` for ``n`` random 2-feet stances (float64)."""
  import jax
  import jax.numpy as jnp

  from capjax.capturability import walk_lp_data
  from capjax.scenarios import random_multi_contact

  st = random_multi_contact(jax.random.PRNGKey(seed), n, 2, coplanar=True, dtype=jnp.float64)
  speed = jnp.linalg.norm(st.com_vel, axis=-1, keepdims=True)
  g_hat = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), st.com.shape)
  W, a, b0, _ = walk_lp_data(st.contacts, st.com, st.com_vel / speed, g_hat)
  return np.asarray(W), np.asarray(a), np.asarray(b0)


def time_capjax_lp(W, a, b0, dtype, min_time: float) -> dict:
  """capjax's tableau on every LP at once: ``(t*, status, n_pivots)`` and the warm time per LP."""
  import jax
  import jax.numpy as jnp

  from capjax import simplex
  from capjax.types import Config

  cfg = Config()
  tol = cfg.tol(jnp.dtype(dtype))
  layout = simplex.Layout(n_lam=W.shape[-1])

  def one(W, a, b0):
    lp = simplex.init(W, a, b0, jnp.zeros_like(b0), 0.0, 1.0, tol)
    sol = simplex.solve(lp, layout, tol, cfg.max_iterations, cfg.bland_after)
    return simplex.t_value(sol.lp, layout)[0], sol.status, sol.n_pivots

  f = jax.jit(jax.vmap(one))
  args = [jnp.asarray(x, dtype) for x in (W, a, b0)]
  t0 = time.perf_counter()
  out = jax.block_until_ready(f(*args))
  first = time.perf_counter() - t0
  warm = bench_core.time_warm(lambda: jax.block_until_ready(f(*args)), min_time, 10 * min_time)
  med = float(np.median(warm))
  t, status, piv = (np.asarray(x) for x in out)
  return dict(t=t.astype(float), status=status, pivots=piv, first_s=first, per_lp_s=med / len(t))


def time_highs(W, a, b0, n: int) -> dict:
  """SciPy HiGHS, one LP per ``linprog`` call, on the first ``n`` LPs."""
  from scipy.optimize import linprog

  N = W.shape[-1]
  t, status = np.full(n, np.nan), np.zeros(n, int)
  c = np.zeros(N + 1)
  c[-1] = 1.0  # minimize t = ddalpha
  bounds = [(0, None)] * N + [(None, None)]
  t0 = time.perf_counter()
  for i in range(n):
    r = linprog(c, A_eq=np.column_stack([W[i], a[i]]), b_eq=b0[i], bounds=bounds, method="highs")
    status[i] = r.status
    if r.status == 0:
      t[i] = r.x[-1]
  return dict(t=t, status=status, per_lp_s=(time.perf_counter() - t0) / n)


def time_qpax(W, a, b0, n: int, min_time: float):
  """qpax (a vmapped interior-point QP solver) on the first ``n`` LPs where installed, else None (not a dependency)."""
  if importlib.util.find_spec("qpax") is None:
    return None
  import jax
  import jax.numpy as jnp
  import qpax

  N = W.shape[-1]
  A = jnp.asarray(np.concatenate([W[:n], a[:n, :, None]], -1))
  b = jnp.asarray(b0[:n])
  c = jnp.zeros(N + 1).at[-1].set(1.0)
  # lam >= 0 as G x <= h, t free; an LP is a QP with Q = 0 (a tiny ridge keeps the IPM's systems regular).
  G, h = -jnp.eye(N + 1)[:N], jnp.zeros(N)
  Q = 1e-8 * jnp.eye(N + 1)
  f = jax.jit(jax.vmap(lambda A, b: qpax.solve_qp_primal(Q, c, A, b, G, h)))
  t0 = time.perf_counter()
  x = np.asarray(jax.block_until_ready(f(A, b)))
  first = time.perf_counter() - t0
  warm = bench_core.time_warm(lambda: jax.block_until_ready(f(A, b)), min_time, 10 * min_time)
  return dict(t=x[:, -1], per_lp_s=float(np.median(warm)) / n, first_s=first)


def lp_section(n: int, n_highs: int, seed: int, min_time: float, dtypes) -> str:
  W, a, b0 = lp_data(n, seed)
  highs = time_highs(W, a, b0, n_highs)
  ok_h = highs["status"] == 0
  lines = ["## One LP: capjax's tableau against general LP solvers", "",
           f"LP (25) at `alpha = 0` (`ddalpha_min`: 6 equality rows, {W.shape[-1]} generators + `ddalpha`) of "
           f"{n:,} random stances of 2 flat feet (`capjax.scenarios.random_multi_contact`, mu = 0.5, seed {seed}). "
           f"capjax: `capjax.simplex.init` + `solve` vmapped over all {n:,} LPs, median warm time / {n:,}. "
           f"HiGHS: `scipy.optimize.linprog(method='highs')`, one call per LP, the first {n_highs}. "
           "`agree` = share of those where both report an optimum and the optimal `ddalpha` agrees to "
           "`tol (1 + |value|)` (tol 1e-6 in float64, 1e-4 in float32), or where both report no optimum.", "",
           "| solver | dtype | LPs timed | us per LP | first call [s] | pivots mean / max | agree with HiGHS |",
           "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
           f"| SciPy HiGHS (one LP per call) | float64 | {n_highs} | {highs['per_lp_s'] * 1e6:,.1f} | - | - | - |"]
  for dtype in dtypes:
    cj = time_capjax_lp(W, a, b0, dtype, min_time)
    ok_c = cj["status"][:n_highs] == 0
    tc, th = cj["t"][:n_highs], highs["t"]
    close = np.abs(tc - th) <= (1e-6 if dtype == "float64" else 1e-4) * (1 + np.abs(th))
    agree = np.mean(np.where(ok_c & ok_h, close, ok_c == ok_h))
    lines.append(f"| capjax tableau (vmapped) | {dtype} | {n:,} | {cj['per_lp_s'] * 1e6:,.2f} | {cj['first_s']:.2f} | "
                 f"{cj['pivots'].mean():.1f} / {cj['pivots'].max()} | {agree:.2%} |")
    log(f"LP: capjax {dtype} {cj['per_lp_s'] * 1e6:.2f} us/LP, agree {agree:.2%}")
  r = time_qpax(W, a, b0, n_highs, min_time)
  if r is None:
    lines.append("| qpax | - | - | not installed | - | - | - |")
  else:
    close = np.abs(r["t"] - highs["t"]) <= 1e-3 * (1 + np.abs(highs["t"]))
    lines.append(f"| qpax (vmapped interior point) | float64 | {n_highs} | {r['per_lp_s'] * 1e6:,.1f} | "
                 f"{r['first_s']:.2f} | - | {np.mean(close[ok_h]):.2%} of HiGHS optima to 1e-3 |")
  lines.append(f"\nHiGHS: {int(ok_h.sum())} of {n_highs} LPs optimal, "
               f"statuses (0 optimal, 2 infeasible, 3 unbounded) "
               f"{ {int(k): int(v) for k, v in zip(*np.unique(highs['status'], return_counts=True))} }.")
  return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# MJX labelling, the plot, the report.
# ---------------------------------------------------------------------------
def mjx_section(batches, steps: int, float32: bool, out: Path) -> str:
  if importlib.util.find_spec("mujoco") is None:
    return "## MJX rollout labelling\n\nNot run: mujoco is not installed.\n"
  cmd = [sys.executable, str(REPO / "scripts" / "bench_mjx.py"), "--scenes", "flat", "--batches",
         *map(str, batches), "--steps", str(steps), "--out", str(out)] + (["--float32"] if float32 else [])
  subprocess.run(cmd, check=True)
  text = (out / "bench_mjx.md").read_text().replace(f" --out {out}", "")
  import jax
  pinned = ("On CPU, `bench_mjx.py` runs on one core (multi-threaded MJX rollouts can hang there: "
            "`capjax.mjx.experiment`).\n\n" if jax.default_backend() == "cpu" else "")
  return "## MJX rollout labelling against `mjx.step`\n\n" + pinned + text


def plot(rows, path: Path) -> bool:
  """states/s against batch, one line per (setting, dtype) of the engine's rows."""
  try:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
  except ImportError:
    return False
  fig, ax = plt.subplots(figsize=(6.5, 4.2))
  keys = sorted({(r["setting"], r["dtype"]) for r in rows if r["fn"] == "capturability"})
  settings = sorted({k[0] for k in keys})
  for setting, dtype in keys:  # a colour per setting, a line style per dtype
    rs = sorted((r for r in rows if r["fn"] == "capturability" and r["setting"] == setting and r["dtype"] == dtype),
                key=lambda r: r["size"])
    ax.plot([r["size"] for r in rs], [r["rate"] for r in rs], "o-" if dtype == "float64" else "s--",
            color=f"C{settings.index(setting)}", label=f"{setting} contacts, {dtype}")
  ax.set_xscale("log")
  ax.set_yscale("log")
  ax.set_xlabel("batch (states per call)")
  ax.set_ylabel("states / s (warm)")
  ax.set_title("capjax.capturability throughput")
  ax.grid(True, which="both", alpha=0.3)
  ax.legend(fontsize=8)
  fig.tight_layout()
  path.parent.mkdir(parents=True, exist_ok=True)
  fig.savefig(path, dpi=120)
  plt.close(fig)
  return True


def parse_args(argv):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
  p.add_argument("--quick", action="store_true", help="small sizes in every section")
  p.add_argument("--lp-states", type=int, help=f"LPs per capjax measurement (default {LP_FULL[0]}, --quick "
                 f"{LP_QUICK[0]})")
  p.add_argument("--highs-lps", type=int, help=f"LPs timed with HiGHS (default {LP_FULL[1]}, --quick {LP_QUICK[1]})")
  p.add_argument("--mjx-batches", type=int, nargs="*", help=f"MJX batches (default {MJX_FULL[0]}, --quick "
                 f"{MJX_QUICK[0]}; none: skip)")
  p.add_argument("--mjx-steps", type=int, help=f"MJX steps (default {MJX_FULL[1]}, --quick {MJX_QUICK[1]})")
  p.add_argument("--mjx-float32", action="store_true", help="simulate and label in float32 (default float64)")
  p.add_argument("--out", type=Path, default=REPO / "docs" / "benchmarks.md")
  p.add_argument("--figure", type=Path, default=REPO / "docs" / "figures" / "throughput_vs_batch.png")
  args, core = p.parse_known_args(argv)
  for key, full, quick in (("lp_states", LP_FULL[0], LP_QUICK[0]), ("highs_lps", LP_FULL[1], LP_QUICK[1]),
                           ("mjx_batches", MJX_FULL[0], MJX_QUICK[0]), ("mjx_steps", MJX_FULL[1], MJX_QUICK[1])):
    if getattr(args, key) is None:
      setattr(args, key, quick if args.quick else full)
  if args.highs_lps > args.lp_states:
    p.error("--highs-lps must be at most --lp-states")
  # Everything else goes to bench_core (which rejects what it does not know).
  return args, core + (["--quick"] if args.quick else [])


def main(argv=None) -> int:
  argv = sys.argv[1:] if argv is None else list(argv)
  args, core_argv = parse_args(argv)
  command = shlex.join(["python", "scripts/bench.py", *argv])
  t0 = time.perf_counter()
  with tempfile.TemporaryDirectory() as tmp:
    tmp = Path(tmp)
    bench_core.main(core_argv + ["--out", str(tmp / "core.md"), "--json", str(tmp / "core.json")])
    core = json.loads((tmp / "core.json").read_text())
    core_md = (tmp / "core.md").read_text()
    core_md = core_md.split(bench_core.OTHER_SECTIONS)[0].rstrip() + "\n"
    core_md = core_md.replace("# capjax core throughput", "## Core engine and baselines", 1)
    core_md = core_md.replace(shlex.join(["--out", str(tmp / "core.md"), "--json", str(tmp / "core.json")]), "")
    dtypes = sorted({r["dtype"] for r in core["rows"]}, reverse=True)  # float64 first
    import jax
    jax.config.update("jax_enable_x64", True)  # bench_core set it already; the LPs are float64 data
    lp_md = lp_section(args.lp_states, args.highs_lps, 0, 0.5 if args.quick else 1.0, dtypes)
    mjx_md = mjx_section(args.mjx_batches, args.mjx_steps, args.mjx_float32, tmp / "mjx") if args.mjx_batches \
        else "## MJX rollout labelling\n\nNot run (`--mjx-batches` given no sizes).\n"
  has_plot = plot(core["rows"], args.figure)
  fig_rel = args.figure.resolve().relative_to(args.out.resolve().parent) if has_plot else None
  head = ["## The full run of scripts/bench.py", "",
          f"Produced by `{command}` ({time.perf_counter() - t0:.0f} s) on: {machine()}.", "",
          "Sections: the core engine and the baselines (with the float64 reference), one LP against general LP "
          "solvers, MJX rollout labelling, the throughput-vs-batch plot. Rerun the command to refresh them; "
          "the sections after the marker line at the end come from other scripts and are kept.", ""]
  if fig_rel is not None:
    head += [f"![throughput vs batch]({fig_rel})", ""]
  text = "\n".join(head) + "\n" + core_md + "\n" + lp_md + "\n" + mjx_md
  old = args.out.read_text() if args.out.exists() else ""
  rest = old[old.index(bench_core.OTHER_SECTIONS):] if bench_core.OTHER_SECTIONS in old else ""
  args.out.parent.mkdir(parents=True, exist_ok=True)
  args.out.write_text(bench_core.kept_head(old) + text + ("\n" + rest if rest else ""))
  log(f"wrote {args.out}" + (f" and {args.figure}" if has_plot else ""))
  return 0


if __name__ == "__main__":
  sys.exit(main())
