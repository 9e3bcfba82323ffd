#!/usr/bin/env python
"""Throughput of ``capjax.capturability`` and the baselines vs batch size, contacts and dtype.

For every contact setting (``2c`` = 2 coplanar contacts, ``2``, ``3``, ``4``
contacts, 4 corner points each) one pool of random states is generated in
float64 (:func:`capjax.scenarios.random_multi_contact`) and every batch is
drawn from it: sliced when the pool is large enough, tiled otherwise (tiling is
fine for throughput, but see the note it writes: a vmapped batch runs as long
as its slowest state, and a tiled batch has fewer distinct states to be slow).

Each dtype runs in its own subprocess, because float64 needs
``jax_enable_x64`` from the start and float32 should run as a float32 user runs
it (x64 off); both load the same pools, cast to their dtype.

Per (setting, dtype, batch size) it reports the first call (compilation + one
run) apart from the warm runs, which are timed with ``jax.block_until_ready``
and repeated until at least ``--min-time`` seconds (and 3 runs) have passed;
the throughput is batch / median warm time. In the same run it times the
float64 NumPy/SciPy reference (:mod:`capjax.reference`), one state at a time,
for the speed-up factor; "n/a" when the reference is not importable.

The Markdown report (machine, versions, date, command line, tables) goes to
``--out`` (default ``docs/benchmarks.md``) and to stdout.

  python scripts/bench_core.py --quick           # CI: small sizes, ~2 min on 2 cores
  python scripts/bench_core.py                   # sizes 1 .. 1e5 (long)
  python scripts/bench_core.py --sizes 1 100 1000 10000 --contacts 2 4 --dtypes float64
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _common import cpu_model  # noqa: E402  (scripts/ is on sys.path when run as a script)

REPO = Path(__file__).resolve().parents[1]
SETTINGS = {"2c": (2, True), "2": (2, False), "3": (3, False), "4": (4, False)}  # name -> (n_contacts, coplanar)
INPUT_KEYS = ("com", "com_vel", "mass", "points", "normals", "mu", "mask")
GOAL = 1e5  # states/s, float64, batch 1e5, 2 contacts
MIN_REPS = 3
QUICK = dict(sizes=[1, 100], pool=100, ref_states=20, min_time=0.3)
FULL = dict(sizes=[1, 100, 1000, 10_000, 100_000], pool=2000, ref_states=100, min_time=1.0)


def log(msg: str) -> None:
  print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------
# Worker: one dtype, all settings and sizes (runs in its own process).
# ---------------------------------------------------------------------------
def batch_of(pool: dict, size: int) -> dict:
  """``size`` states from ``pool``: its first ``size``, tiled when it has fewer."""
  n = len(pool["com"])
  idx = np.arange(size) % n
  return {k: v[idx] for k, v in pool.items()}


def time_warm(fn, min_time: float, max_time: float) -> list:
  """Wall times of warm calls of ``fn``: at least ``MIN_REPS`` and ``min_time`` s
  in total, unless one call alone takes longer than ``max_time``."""
  times = []
  while True:
    t0 = time.perf_counter()
    fn()
    times.append(time.perf_counter() - t0)
    total = sum(times)
    if (len(times) >= MIN_REPS and total >= min_time) or total >= max_time:
      return times


def run_worker(dtype_name: str, pools_path: str, sizes: list, min_time: float, result_path: str,
               baselines: bool = True, compact=None, chunk_size=None) -> None:
  import jax

  jax.config.update("jax_enable_x64", dtype_name == "float64")
  import capjax

  config = capjax.Config(compact=compact, chunk_size=chunk_size)

  sources = source_hash()
  dtype = np.dtype(dtype_name)
  rows = []
  with np.load(pools_path) as f:
    pools = {}
    for key in f.files:
      setting, name = key.split("/")
      pools.setdefault(setting, {})[name] = f[key]
  for setting, pool in pools.items():
    for size in sizes:
      x = {k: (v.astype(dtype) if v.dtype.kind == "f" else v) for k, v in batch_of(pool, size).items()}
      x = jax.device_put(x)
      contacts = capjax.Contacts(points=x["points"], normals=x["normals"], mu=x["mu"], mask=x["mask"])
      # The engine, and beside it the paper's baselines on the same states
      # (jitted with the states as arguments: closed-over arrays would be
      # folded into the program as constants).
      fns = {
          "capturability": lambda x, c: capjax.capturability(x["com"], x["com_vel"], c, x["mass"], config=config),
          "cp_convex_hull": lambda x, c: capjax.capture_point_margin(x["com"], x["com_vel"], c, "convex_hull"),
          "cp_support_polygon": lambda x, c: capjax.capture_point_margin(x["com"], x["com_vel"], c,
                                                                         "support_polygon"),
          "robustness": lambda x, c: capjax.static_equilibrium_robustness(x["com"], c, x["mass"]),
      }
      for fn_name, fn in fns.items():
        if fn_name != "capturability" and not baselines:
          continue
        call = fn if fn_name == "capturability" else jax.jit(fn)
        call_ready = lambda: jax.block_until_ready(call(x, contacts))
        # Settings of equal shapes (2c and 2) would share a compilation: clear
        # the caches so that every first call includes its own.
        jax.clear_caches()
        t0 = time.perf_counter()
        res = call_ready()
        first = time.perf_counter() - t0
        warm = time_warm(call_ready, min_time, max_time=10 * min_time)
        med = statistics.median(warm)
        row = dict(fn=fn_name, setting=setting, dtype=dtype_name, size=size, distinct=min(size, len(pool["com"])),
                   first_s=first, warm_s=med, reps=len(warm), rate=size / med)
        if fn_name == "capturability":
          assert res.margin.dtype == dtype, (res.margin.dtype, dtype)  # capjax follows the input dtype
          piv = np.asarray(res.n_pivots)
          row.update(pivots_mean=float(piv.mean()), pivots_max=int(piv.max()),
                     max_iter=int(np.sum(np.asarray(res.status) == int(capjax.Status.MAX_ITERATIONS))))
        rows.append(row)
        log(f"[{dtype_name}] {fn_name:>18} {setting:>2} contacts, batch {size:>6}: first call {first:6.2f} s, "
            f"warm {med * 1e3:9.2f} ms x{len(warm)}, {size / med:10.0f} states/s")
  info = dict(backend=jax.default_backend(), devices=[str(d) for d in jax.devices()], jax=jax.__version__,
              jaxlib=_jaxlib_version(), config=repr(config), sources=sources)
  Path(result_path).write_text(json.dumps(dict(rows=rows, info=info)))


def source_hash() -> str:
  """A short hash of the capjax modules imported so far, as they are on disk now.

  Workers take it right after importing capjax: the package may be edited while
  a long run goes on, and this tells whether all rows measured the same code.
  """
  h = hashlib.sha256()
  modules = sorted((name, m.__file__) for name, m in list(sys.modules.items())
                   if name.split(".")[0] == "capjax" and getattr(m, "__file__", None))
  for name, path in modules:
    h.update(name.encode() + b"\0" + Path(path).read_bytes())
  return h.hexdigest()[:12]


def _jaxlib_version() -> str:
  try:
    import jaxlib
    return jaxlib.__version__
  except Exception:
    return "?"


# ---------------------------------------------------------------------------
# Parent: pools, reference, workers, report.
# ---------------------------------------------------------------------------
def make_pools(settings: list, n: int, seed: int) -> tuple:
  """float64 pools of ``n`` states per setting, and the generation time of each."""
  import jax

  from capjax.scenarios import random_multi_contact

  pools, gen_s = {}, {}
  for i, name in enumerate(settings):
    k, coplanar = SETTINGS[name]
    t0 = time.perf_counter()
    state = jax.block_until_ready(random_multi_contact(jax.random.PRNGKey(seed + i), n, k, coplanar=coplanar,
                                                       dtype=np.float64))
    gen_s[name] = time.perf_counter() - t0
    c = state.contacts
    arrays = dict(com=state.com, com_vel=state.com_vel, mass=state.mass, points=c.points, normals=c.normals,
                  mu=c.mu, mask=c.mask)
    pools[name] = {k: np.asarray(v) for k, v in arrays.items()}
    log(f"pool {name:>2}: {n} states generated in {gen_s[name]:.1f} s")
  return pools, gen_s


def time_reference_baselines(pool: dict, n: int) -> dict:
  """Mean wall time per state [s] of the SciPy reference of each baseline (first ``n`` states)."""
  from capjax import reference as R

  out = {}
  m = pool["mask"]
  jobs = {
      "cp_convex_hull": lambda i: R.reference_convex_hull_margin(
          R.reference_capture_point(pool["com"][i], pool["com_vel"][i], pool["points"][i], m[i], height=1.0),
          pool["points"][i][m[i], :2]),
      "robustness": lambda i: R.reference_robustness(pool["com"][i], pool["points"][i][m[i]], pool["normals"][i][m[i]],
                                                     pool["mu"][i][m[i]], pool["mass"][i]),
      # 720 support LPs per polygon: a few states only.
      "cp_support_polygon": lambda i: R.reference_support_polygon(pool["points"][i][m[i]], pool["normals"][i][m[i]],
                                                                  pool["mu"][i][m[i]]),
  }
  for name, job in jobs.items():
    k = min(n, len(pool["com"])) if name != "cp_support_polygon" else min(3, len(pool["com"]))
    t0 = time.perf_counter()
    for i in range(k):
      job(i)
    out[name] = dict(states=k, per_state_s=(time.perf_counter() - t0) / k)
  return out


def time_reference(pool: dict, n: int):
  """Mean wall time per state [s] of the reference, and its mean LP / piece counts."""
  try:
    from capjax.reference import reference_capturability
  except ImportError:
    return None
  n = min(n, len(pool["com"]))
  lps, pieces = [], []
  t0 = time.perf_counter()
  for i in range(n):
    r = reference_capturability(pool["com"][i], pool["com_vel"][i], pool["points"][i], pool["normals"][i],
                                pool["mu"][i], pool["mass"][i], mask=pool["mask"][i])
    lps.append(r.n_lps)
    pieces.append(r.n_pieces)
  per_state = (time.perf_counter() - t0) / n
  return dict(states=n, per_state_s=per_state, lps_mean=float(np.mean(lps)), pieces_mean=float(np.mean(pieces)))


def git_revision() -> str:
  try:
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                         check=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO, capture_output=True,
                           text=True).stdout.strip()
    return rev + (" (with uncommitted changes)" if dirty else "")
  except (OSError, subprocess.CalledProcessError):
    return "unknown"


def _fmt_rate(x: float) -> str:
  return f"{x:,.0f}"


def report(args, rows: list, infos: dict, refs: dict, gen_s: dict, pool_n: int, command: str,
           revision: str) -> str:
  """The Markdown report."""
  affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
  load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
  now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
  import scipy

  info = next(iter(infos.values()))
  hashes = {dtype: i["sources"] for dtype, i in infos.items()}
  same = len(set(hashes.values())) == 1
  sources = ", ".join(f"{d}: {h}" for d, h in hashes.items()) + (
      "" if same else " (**differ: capjax was edited during the run; the dtypes measured different code**)")
  out = [
      "# capjax core throughput",
      "",
      f"Produced by `{command}` on {now}.",
      "",
      "| machine | |",
      "| --- | --- |",
      f"| CPU | {cpu_model()} |",
      f"| cores | os.cpu_count() = {os.cpu_count()}, usable (affinity) = {affinity} |",
      f"| load average at start (1, 5, 15 min) | {load} |",
      f"| jax / jaxlib | {info['jax']} / {info['jaxlib']} |",
      f"| backend, devices | {info['backend']}, {', '.join(info['devices'])} |",
      f"| python, numpy, scipy | {platform.python_version()}, {np.__version__}, {scipy.__version__} |",
      f"| capjax revision at start | {revision} |",
      f"| capjax sources (sha256/12) per worker | {sources} |",
      f"| engine config | `{info['config']}` |",
      "",
      "Settings: `2c` = 2 coplanar contacts (flat ground), `2`/`3`/`4` = 2/3/4 contacts placed and tilted at "
      "random (`capjax.scenarios.random_multi_contact`, mu = 0.5); each contact is a rectangle of 4 corner points.",
      f"Each setting uses one pool of {pool_n} distinct float64 states (generation: "
      + ", ".join(f"{k}: {v:.1f} s" for k, v in gen_s.items())
      + "); float32 runs use the same states cast to float32. Larger batches tile the pool: fine for throughput, "
      "but a vmapped batch runs until its slowest state is done and a tiled batch has only the pool's worst case, "
      "so rates of tiled batches (`distinct` < `batch`) may be optimistic.",
      "",
      "`first call` = compilation + one run; `warm` = median of `reps` warm runs (each timed with "
      "`jax.block_until_ready`, at least 3 runs and "
      f"{args.min_time:g} s, unless one run exceeds {10 * args.min_time:g} s); states/s = batch / warm; speed-up = "
      "reference time per state x capjax states/s. `n_pivots` over the batch; `MAX_ITER` = states that hit "
      "`Config.max_iterations`.",
      "",
      "| contacts | dtype | batch | distinct | first call [s] | warm [ms] | reps | states/s | us/state "
      "| speed-up vs ref | n_pivots mean / max | MAX_ITER |",
      "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
  ]
  core = [r for r in rows if r["fn"] == "capturability"]
  for r in core:
    ref = refs.get(r["setting"])
    speedup = f"{r['rate'] * ref['per_state_s']:,.1f}x" if ref else "n/a"
    out.append(f"| {r['setting']} | {r['dtype']} | {r['size']} | {r['distinct']} | {r['first_s']:.2f} "
               f"| {r['warm_s'] * 1e3:.3f} | {r['reps']} | {_fmt_rate(r['rate'])} | {1e6 / r['rate']:.2f} "
               f"| {speedup} | {r['pivots_mean']:.1f} / {r['pivots_max']} | {r['max_iter']} |")
  out += ["", "Reference (`capjax.reference.reference_capturability`, float64 NumPy + SciPy HiGHS, one state per "
          "call, the first states of each pool):", "",
          "| contacts | states | ms/state | states/s | LPs/state (mean) | pieces/state (mean) |",
          "| --- | ---: | ---: | ---: | ---: | ---: |"]
  for setting in gen_s:
    ref = refs.get(setting)
    if ref:
      out.append(f"| {setting} | {ref['states']} | {ref['per_state_s'] * 1e3:.2f} | {1 / ref['per_state_s']:,.1f} "
                 f"| {ref['lps_mean']:.1f} | {ref['pieces_mean']:.1f} |")
    else:
      out.append(f"| {setting} | n/a | n/a | n/a | n/a | n/a |")
  others = [r for r in rows if r["fn"] != "capturability"]
  if others:
    rate_of = {(r["setting"], r["dtype"], r["size"]): r["rate"] for r in core}
    out += ["", "Baselines (`capjax.baselines`, jitted, on the same states): the capture point's margin to the "
            "convex hull and to the support polygon (one polygon per state: every random state has its own "
            "stance), and the static-equilibrium robustness LP. `vs engine` = capjax.capturability's time / the "
            "baseline's time at the same batch (> 1: the baseline is cheaper). `ref ms/state` = the SciPy "
            "reference (`capjax.reference`, one state per call; the support polygon by 720 support LPs).", "",
            "| baseline | contacts | dtype | batch | first call [s] | warm [ms] | states/s | vs engine | ref ms/state |",
            "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in others:
      ref = refs.get(r["setting"], {}).get("baselines", {}).get(r["fn"])
      eng = rate_of.get((r["setting"], r["dtype"], r["size"]))
      ref_txt = f"{ref['per_state_s'] * 1e3:.2f}" if ref else "n/a"
      eng_txt = f"{r['rate'] / eng:.2f}" if eng else "n/a"
      out.append(f"| {r['fn']} | {r['setting']} | {r['dtype']} | {r['size']} | {r['first_s']:.2f} "
                 f"| {r['warm_s'] * 1e3:.3f} | {_fmt_rate(r['rate'])} | {eng_txt} | {ref_txt} |")
  out += ["", "Goal: 1e5 states/s in float64 at batch 1e5 with 2 contacts."]
  for setting in (s for s in ("2", "2c") if s in gen_s):
    f64 = [r for r in core if r["setting"] == setting and r["dtype"] == "float64"]
    hit = [r for r in f64 if r["size"] == 100_000]
    if hit:
      rate = hit[0]["rate"]
      verdict = "met" if rate >= GOAL else "not met"
      out.append(f"- `{setting}`: {_fmt_rate(rate)} states/s = {rate / GOAL:.2f} x the goal ({verdict}).")
    elif f64:
      big = max(f64, key=lambda r: r["size"])
      out.append(f"- `{setting}`: batch 1e5 not measured in this run; at batch {big['size']}: "
                 f"{_fmt_rate(big['rate'])} states/s = {big['rate'] / GOAL:.2f} x the goal.")
    else:
      out.append(f"- `{setting}`: float64 not measured in this run.")
  return "\n".join(out) + "\n"


def parse_args(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
  p.add_argument("--sizes", type=int, nargs="+", help=f"batch sizes (default: {FULL['sizes']}; --quick: "
                 f"{QUICK['sizes']})")
  p.add_argument("--contacts", nargs="+", choices=tuple(SETTINGS), default=list(SETTINGS),
                 help="contact settings; 2c = 2 coplanar (default: all)")
  p.add_argument("--dtypes", nargs="+", choices=("float64", "float32"), default=["float64", "float32"])
  p.add_argument("--quick", action="store_true", help="small sizes and pool, short timings (for CI)")
  p.add_argument("--pool", type=int, help=f"distinct states per setting (default: {FULL['pool']}; --quick: "
                 f"{QUICK['pool']}); capped at the largest size")
  p.add_argument("--ref-states", type=int, help=f"states timed with the reference (default: {FULL['ref_states']}; "
                 f"--quick: {QUICK['ref_states']}; 0: skip)")
  p.add_argument("--min-time", type=float, help=f"seconds of warm runs per measurement (default: "
                 f"{FULL['min_time']}; --quick: {QUICK['min_time']})")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--compact", type=int, help="capjax.Config.compact of the engine (default: its default)")
  p.add_argument("--chunk-size", type=int, help="capjax.Config.chunk_size of the engine (default: its default)")
  p.add_argument("--no-baselines", dest="baselines", action="store_false",
                 help="time the engine only (not the capture-point baselines and the robustness LP)")
  p.add_argument("--out", type=Path, default=REPO / "docs" / "benchmarks.md")
  p.add_argument("--json", type=Path, help="also write the measured rows (and the reference's) here")
  p.add_argument("--worker", metavar="DTYPE", help=argparse.SUPPRESS)  # internal: one dtype's subprocess
  p.add_argument("--pools-file", help=argparse.SUPPRESS)
  p.add_argument("--result-file", help=argparse.SUPPRESS)
  args = p.parse_args(argv)
  defaults = QUICK if args.quick else FULL
  for key, value in defaults.items():
    if getattr(args, key) is None:
      setattr(args, key, value)
  if min(args.sizes) < 1 or args.pool < 1 or args.ref_states < 0 or args.min_time <= 0:
    p.error("sizes and --pool must be >= 1, --ref-states >= 0 and --min-time > 0")
  return args


#: The line after which ``docs/benchmarks.md`` holds sections of other scripts, kept on a rerun.
OTHER_SECTIONS = "<!-- other benchmarks: kept by scripts/bench_core.py -->"
#: The line that ends ``docs/benchmarks.md``'s opening table of current numbers (written by hand), kept on a rerun.
HEAD_END = "<!-- end of the current numbers: kept by scripts/bench.py and scripts/bench_core.py -->"


def kept_head(old: str) -> str:
  """The hand-written opening of ``old`` up to :data:`HEAD_END` (empty where there is none)."""
  return old[:old.index(HEAD_END) + len(HEAD_END)] + "\n\n" if HEAD_END in old else ""


def main(argv=None) -> int:
  args = parse_args(argv)
  if args.worker:
    run_worker(args.worker, args.pools_file, args.sizes, args.min_time, args.result_file, args.baselines,
               args.compact, args.chunk_size)
    return 0
  command = shlex.join(["python", "scripts/bench_core.py", *(sys.argv[1:] if argv is None else argv)])
  t_start = time.perf_counter()
  revision = git_revision()
  import jax

  jax.config.update("jax_enable_x64", True)  # the pools and the reference are float64
  pool_n = min(args.pool, max(args.sizes))
  pools, gen_s = make_pools(args.contacts, pool_n, args.seed)
  refs = {}
  if args.ref_states:
    for name, pool in pools.items():
      ref = time_reference(pool, args.ref_states)
      if ref is None:
        log("capjax.reference is not importable: reference columns are n/a")
        break
      refs[name] = ref
      log(f"reference {name:>2}: {ref['per_state_s'] * 1e3:.2f} ms/state over {ref['states']} states")
      if args.baselines:
        ref["baselines"] = time_reference_baselines(pool, args.ref_states)
  rows, infos = [], {}
  with tempfile.TemporaryDirectory() as tmp:
    pools_file = os.path.join(tmp, "pools.npz")
    np.savez(pools_file, **{f"{s}/{k}": v for s, pool in pools.items() for k, v in pool.items()})
    for dtype in args.dtypes:
      result_file = os.path.join(tmp, f"{dtype}.json")
      cmd = [sys.executable, __file__, "--worker", dtype, "--pools-file", pools_file, "--result-file", result_file,
             "--sizes", *map(str, args.sizes), "--min-time", str(args.min_time)]
      if not args.baselines:
        cmd.append("--no-baselines")
      for flag, value in (("--compact", args.compact), ("--chunk-size", args.chunk_size)):
        if value is not None:
          cmd += [flag, str(value)]
      subprocess.run(cmd, check=True)
      result = json.loads(Path(result_file).read_text())
      rows += result["rows"]
      infos[dtype] = result["info"]
  rows.sort(key=lambda r: (list(SETTINGS).index(r["setting"]), args.dtypes.index(r["dtype"]), r["size"]))
  text = report(args, rows, infos, refs, gen_s, pool_n, command, revision)
  text += f"\nTotal benchmark time: {time.perf_counter() - t_start:.0f} s.\n"
  args.out.parent.mkdir(parents=True, exist_ok=True)
  # Other scripts' sections (MJX labelling, several devices) follow a marker
  # line in the same file; a rerun replaces only what comes before it.
  old = args.out.read_text() if args.out.exists() else ""
  rest = old[old.index(OTHER_SECTIONS):] if OTHER_SECTIONS in old else ""
  args.out.write_text(kept_head(old) + text + ("\n" + rest if rest else ""))
  if args.json:
    args.json.write_text(json.dumps(dict(rows=rows, infos=infos, refs=refs, command=command), indent=1))
  print(text)
  log(f"wrote {args.out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
