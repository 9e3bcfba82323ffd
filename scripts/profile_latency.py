"""Where the single-state latency of the jitted engine goes (issue 7), on the machine it runs on.

At batch 1 the engine's arithmetic is tiny (a 6 x 41 tableau); what costs is
XLA's execution of its loops. The compiled CPU program runs each fusion of a
``while_loop`` body as one call (a "thunk") per iteration, so the latency is
about

    dispatch + (fusions outside the loops) x t_call + iterations x (fusions per body) x t_call

This script measures each term:

1. *dispatch*: a jitted function with the engine's inputs and outputs and no work;
2. *latency per state*: ``jax.jit(capjax.capturability)`` on one state at a
   time, for ``--states`` states (and ``capjax.capturability`` itself, whose
   input checks run in Python before the jitted program), with the iterations each took (``n_pivots +
   n_pieces``: one stage iteration does one pivot or one event);
3. *the program*: its ``while`` loops and the fusions in each body (compiled HLO);
4. *calls executed*: the XLA runtime's own trace (``jax.profiler``) of a few
   calls counts the fusions, copies and other thunks one state executes;
5. *t_call*: a loop whose body is ``k`` small unfusable steps, at two trip
   counts, gives the cost of one fusion per iteration.

Prints markdown tables (the optimization log in ``docs/benchmarks.md`` quotes them)::

  python scripts/profile_latency.py --contacts 2 --states 200
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, perfetto_events  # noqa: E402

import capjax  # noqa: E402

_TRIVIAL_OPS = {"get-tuple-element", "tuple", "parameter", "constant", "bitcast"}


def _median_us(fn, *args, reps: int) -> float:
  times = []
  for _ in range(reps):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    times.append(time.perf_counter() - t0)
  return 1e6 * statistics.median(times)


def _computations(hlo: str) -> dict:
  """Compiled HLO text -> {computation name: its instruction lines}."""
  comps, cur = {}, None
  for line in hlo.split("\n"):
    if line and not line.startswith(" ") and line.rstrip().endswith("{"):
      words = line.split()
      cur = (words[1] if words[0] == "ENTRY" else words[0]).lstrip("%")
      comps[cur] = []
    elif line.startswith("}"):
      cur = None
    elif cur is not None:
      comps[cur].append(line)
  return comps


def _op(line: str) -> str:
  m = re.search(r"=\s*(?:\([^=]*?\)|\S+)\s+([a-z\-]+)\(", line)
  return m.group(1) if m else "?"


def loop_bodies(hlo: str):
  """``[(body name, calls per iteration)]`` of every ``while`` in the program, and the entry's calls.

  A call is a top-level instruction of the computation other than tuple
  plumbing and constants: fusions, copies, custom calls, nested control flow.
  """
  comps = _computations(hlo)
  calls = lambda name: sum(v for k, v in Counter(_op(l) for l in comps.get(name, [])).items() if k not in _TRIVIAL_OPS)
  loops = [(body, calls(body) + calls(cond)) for cond, body in re.findall(r"condition=%([\w.\-]+), body=%([\w.\-]+)", hlo)]
  entry = next(line.split()[1].lstrip("%") for line in hlo.split("\n") if line.startswith("ENTRY"))
  return loops, calls(entry)


def thunks_per_call(fn, x, calls: int = 20) -> float:
  """Thunks (fusions, copies, conditionals, ...) the XLA runtime executes per call of ``fn(x)``.

  Counted in the profiler's trace: every event of the device's runtime threads
  that is neither Python (``$...``), nor runtime bookkeeping (``Class::...`` or
  capitalized), nor a loop's own span (``while...``), nor an ``end:`` marker.
  """
  for _ in range(3):
    jax.block_until_ready(fn(x))
  events = perfetto_events(lambda: [jax.block_until_ready(fn(x)) for _ in range(calls)])
  keep = lambda n: not (n.startswith(("$", "end:", "while")) or "::" in n or n[:1].isupper())
  return sum(1 for e in events if e.get("ph") == "X" and keep(e["name"])) / calls


def call_cost_us(dtype, reps: int):
  """Microseconds per fusion per loop iteration, from loops of ``k`` small unfusable steps (k = 16, 64)."""
  x = jnp.ones((8, 41), dtype)
  rows = []
  for k in (16, 64):
    def body(i, t, k=k):
      for j in range(k):  # argmin, a column gather and a rank-1 update: each step ends a fusion
        col = jnp.argmin(t[j % 8] + i)
        t = t - 1e-3 * jnp.outer(t[:, col], t[j % 8])
      return t
    times = {}
    for trips in (25, 100):
      f = jax.jit(lambda t, trips=trips, body=body: jax.lax.fori_loop(0, trips, body, t))
      jax.block_until_ready(f(x))
      times[trips] = _median_us(f, x, reps=reps)
    per_body = loop_bodies(f.lower(x).compile().as_text())[0][0][1]
    per_iter = (times[100] - times[25]) / 75
    rows.append((k, per_body, per_iter, per_iter / per_body))
  return rows


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--contacts", type=int, default=2)
  ap.add_argument("--coplanar", action="store_true")
  ap.add_argument("--states", type=int, default=200)
  ap.add_argument("--reps", type=int, default=50, help="warm calls per state (median)")
  ap.add_argument("--float32", action="store_true")
  ap.add_argument("--seed", type=int, default=0)
  args = ap.parse_args(argv)
  dtype = jnp.float32 if args.float32 else jnp.float64
  if not args.float32:
    jax.config.update("jax_enable_x64", True)
  print(f"machine: {machine()}")
  print(f"command: {' '.join(['profile_latency.py'] + (argv if argv is not None else sys.argv[1:]))}\n")

  pool = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(args.seed), args.states, args.contacts,
                                               coplanar=args.coplanar, dtype=dtype)
  states = [jax.device_put(jax.tree_util.tree_map(lambda a, i=i: a[i:i + 1], pool)) for i in range(args.states)]
  engine = jax.jit(lambda s: capjax.capturability(s.com, s.com_vel, s.contacts, s.mass))
  t0 = time.perf_counter()
  jax.block_until_ready(engine(states[0]))
  compile_s = time.perf_counter() - t0
  # The same inputs and outputs, no work: what calling a jitted function costs.
  shape = jax.eval_shape(engine, states[0])
  nothing = jax.jit(lambda s: jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), shape))
  jax.block_until_ready(nothing(states[0]))
  dispatch = _median_us(nothing, states[0], reps=20 * args.reps)

  direct = lambda s: capjax.capturability(s.com, s.com_vel, s.contacts, s.mass)  # no jit of the caller's
  lat, lat_direct, iters, pivots = [], [], [], []
  for s in states:
    r = engine(s)
    lat.append(_median_us(engine, s, reps=args.reps))
    lat_direct.append(_median_us(direct, s, reps=args.reps))
    pivots.append(int(r.n_pivots[0]))
    iters.append(int(r.n_pivots[0]) + int(r.n_pieces[0]))
  lat, iters = np.array(lat), np.array(iters)

  loops, entry_calls = loop_bodies(engine.lower(states[0]).compile().as_text())
  typical = int(np.argmin(np.abs(lat - np.median(lat))))  # the state of median latency
  thunks, thunks_nothing = thunks_per_call(engine, states[typical]), thunks_per_call(nothing, states[typical])
  cost = call_cost_us(dtype, reps=20 * args.reps)
  t_call = float(np.mean([row[3] for row in cost]))
  mean_body = float(np.mean([c for _, c in loops]))

  setting = f"{args.contacts}{'c' if args.coplanar else ''} contacts, {jnp.dtype(dtype).name}, {args.states} states"
  print(f"## Single-state latency ({setting})\n")
  print("| quantity | value |\n| --- | ---: |")
  print(f"| first call (compilation + run) [s] | {compile_s:.1f} |")
  print(f"| latency per state, median / min / max [us] | {np.median(lat):.0f} / {lat.min():.0f} / {lat.max():.0f} |")
  print(f"| capjax.capturability called without the caller's jit (checks at the boundary), median [us] | "
        f"{np.median(lat_direct):.0f} |")
  print(f"| dispatch of a jitted no-op with the same inputs and outputs [us] | {dispatch:.1f} |")
  print(f"| iterations per state (n_pivots + n_pieces), mean / max | {iters.mean():.1f} / {iters.max()} |")
  print(f"| pivots per state, mean | {np.mean(pivots):.1f} |")
  print(f"| while loops in the program; calls per body, mean / min / max | {len(loops)}; {mean_body:.0f} / "
        f"{min(c for _, c in loops)} / {max(c for _, c in loops)} |")
  print(f"| calls outside the loops (entry computation) | {entry_calls} |")
  print(f"| cost of one call per iteration, t_call [us] | {t_call:.3f} |")
  print(f"| calls per body x t_call: one iteration's cost [us] | {mean_body * t_call:.1f} |")
  print(f"| state of median latency: latency [us]; thunks executed per call (profiler); the no-op's | "
        f"{lat[typical]:.0f}; {thunks:.0f}; {thunks_nothing:.0f} |")
  print(f"| that state's latency less dispatch, per thunk executed [us] | {(lat[typical] - dispatch) / thunks:.3f} |")
  print("\nt_call from loops of k small steps (argmin, gather, rank-1 update), trip counts 25 and 100:\n")
  print("| k | calls per body | us per iteration | us per call |\n| ---: | ---: | ---: | ---: |")
  for k, calls, per_iter, per_call in cost:
    print(f"| {k} | {calls} | {per_iter:.2f} | {per_call:.3f} |")


if __name__ == "__main__":
  main()
