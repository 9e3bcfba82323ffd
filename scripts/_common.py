"""Helpers the scripts share: the CPU model, the machine line, a blocking timer, a profiler trace, a docs section
rewriter, run parts."""

from __future__ import annotations

import glob
import gzip
import json
import os
import platform
import re
import shutil
import tempfile
import time
from pathlib import Path

import jax

import capjax

# The scripts are programs: each asks for XLA:CPU's small-loop option before it computes anything, as the
# command line does (capjax.configure_cpu; CAPJAX_CPU_FLAGS=0 leaves XLA_FLAGS as they are).
capjax.configure_cpu()


def cpu_model() -> str:
  """The CPU's model name (``/proc/cpuinfo``), or what ``platform`` knows."""
  try:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
      if line.startswith("model name"):
        return line.split(":", 1)[1].strip()
  except OSError:
    pass
  return platform.processor() or "unknown"


def machine() -> str:
  """One line naming the machine the numbers come from."""
  model = cpu_model()
  dev = ", ".join(str(d) for d in jax.devices())
  return (f"{platform.system()} {platform.machine()}, {model}, os.cpu_count() = {os.cpu_count()}, "
          f"jax {jax.__version__} on {jax.default_backend()} ({dev}), python {platform.python_version()}")


def timed(fn):
  """``(result, seconds)`` of ``fn()`` with the result ready."""
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn())
  return out, time.perf_counter() - t0


def perfetto_events(run, keep_to=None) -> list:
  """The events of a ``jax.profiler`` (Perfetto) trace of ``run()``; ``keep_to``: a folder to copy the trace to."""
  with tempfile.TemporaryDirectory() as d:
    with jax.profiler.trace(d, create_perfetto_trace=True):
      run()
    path = glob.glob(f"{d}/**/perfetto_trace.json.gz", recursive=True)[0]
    if keep_to:
      os.makedirs(keep_to, exist_ok=True)
      shutil.copy(path, keep_to)
    with gzip.open(path) as fh:
      events = json.load(fh)
  return events["traceEvents"] if isinstance(events, dict) else events


def qp_stages(text: str):
  """``"0:1,50:0.25,450:0.04"`` -> ``((0, 1.0), (50, 0.25), (450, 0.04))``: QP stages of ``solve_qp_batch``."""
  return tuple((int(it), float(frac)) for it, frac in (part.split(":") for part in text.split(",")))


def add_study_args(ap, seed: int = 0) -> None:
  """``--seed`` and ``--out`` (the figure's folder), as every study script takes them."""
  ap.add_argument("--seed", type=int, default=seed)
  ap.add_argument("--out", default="docs/figures/", help="folder of the figure")


def start_study(args, argv) -> Path:
  """Creates ``args.out`` and prints the machine and the command line; returns the folder."""
  import sys
  out = Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  print(f"machine: {machine()}")
  print(f"command: {' '.join([Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:]))}")
  return out


def save_figure(fig, path: Path, title: str) -> Path:
  """Titles ``fig`` with ``title`` and the machine, lays it out and writes it to ``path``."""
  fig.suptitle(f"{title}; {machine().split(', jax')[0]}", fontsize=9)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  print(f"\nfigure: {path}")
  return path


def replace_section(doc: Path, start: str, end: str, text: str) -> None:
  """Puts ``text`` (which begins with ``start`` and ends with ``end``) in place of that section of ``doc``,
  or appends it where there is none."""
  old = doc.read_text() if doc.exists() else ""
  if start in old:
    new = re.sub(re.escape(start) + ".*?" + re.escape(end), lambda _: text, old, flags=re.S)
  else:
    new = old.rstrip() + "\n\n" + text + "\n"
  doc.write_text(new)


def part_path(out: Path, setting: str, start: int) -> Path:
  """Where a run's part from state ``start`` of ``setting`` is saved (``<setting>.npz`` for the first)."""
  return out / (f"{setting}.npz" if start == 0 else f"{setting}_from{start}.npz")


def saved_parts(folders, setting: str):
  """The saved parts of ``setting`` in ``folders``, by start index (a later folder's part wins)."""
  found = {}
  for folder in folders:
    for path in sorted(Path(folder).glob(f"{setting}*.npz")):
      tail = path.stem[len(setting):]
      if tail == "" or re.fullmatch(r"_from\d+", tail):
        found[int(tail[5:]) if tail else 0] = path
  return [found[k] for k in sorted(found)]


def add_trial_arguments(p, out: Path, chunk: int, chunk_help: str) -> None:
  """The options of the scripts that run balance-controller trials per setting (states, trials, parts)."""
  p.add_argument("--n", type=int, default=64, help="states per setting")
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--states", type=Path, default=None, help="directory of initial_<scene>.npz to load")
  p.add_argument("--out", type=Path, default=out)
  p.add_argument("--docs", action="store_true", help="rewrite the section of docs/results.md and docs/figures/")
  p.add_argument("--max-time", type=float, default=3.0, help="trial time cap [s]")
  p.add_argument("--dt", type=float, default=1e-3, help="control step [s]")
  p.add_argument("--chunk", type=int, default=chunk, help=chunk_help)
  p.add_argument("--qp-stages", type=qp_stages, default=None,
                 help="QP iteration budget per stage and the fraction of the batch it takes, e.g. 50:1,450:0.125 "
                      "(default: capjax.balance.simulate.Settings)")
  p.add_argument("--qp-solver", choices=["active_set", "admm"], default=None,
                 help="the controller's QP solver (default: capjax.balance.simulate.Settings: active_set)")
  p.add_argument("--qp-threads", type=int, default=None,
                 help="host threads of the active-set solver per process (default: every core)")
  p.add_argument("--max-unsolved", type=int, default=None,
                 help="capped QP steps in a row that end a trial as UNSOLVED (default: capjax.balance.simulate.Settings)")
  p.add_argument("--slots", type=int, default=None, help="trials run at once (default: all of a setting's)")
  p.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
  p.add_argument("--workers", type=int, default=None, help="sampling processes")
  p.add_argument("--start", type=int, default=0, help="index of the first state of this part (see the doc)")
  p.add_argument("--merge", action="store_true", help="run nothing: report the saved parts as one run per setting")
  p.add_argument("--parts", type=Path, nargs="*", default=[], help="more folders of saved parts for --merge")
  p.add_argument("--pause-after", type=float, default=None,
                 help="seconds of this run after which running trials pause: their state goes to "
                      "<out>/<part>.checkpoint.npz, the script exits with code 3, and the same command resumes")


#: Exit code of a run whose trials paused at ``--pause-after`` (the same command resumes it).
PAUSED_EXIT = 3


def checkpoint_path(out: Path, setting: str, start: int) -> Path:
  """Where the paused trials of a part are kept (``<part>.checkpoint.npz``; :func:`saved_parts` skips it)."""
  part = part_path(out, setting, start)
  return part.with_name(part.stem + ".checkpoint.npz")


def finished_earlier(args, setting: str) -> bool:
  """With ``--pause-after``: an earlier call of the same command finished this part (saved, no checkpoint left)."""
  return (args.pause_after is not None and part_path(args.out, setting, args.start).exists()
          and not checkpoint_path(args.out, setting, args.start).exists())


def exit_if_paused(paused, out: Path) -> None:
  """Ends a run whose setting ``paused`` (a name, or None: nothing paused) with :data:`PAUSED_EXIT`."""
  if paused:
    print(f"paused in {paused}: run the same command again (with {out} as it is) to resume", flush=True)
    raise SystemExit(PAUSED_EXIT)


def pause_budget(args, t_start: float):
  """Seconds left before ``--pause-after`` (None: never pause), counted from ``t_start`` (the script's start)."""
  return None if args.pause_after is None else max(0.0, args.pause_after - (time.perf_counter() - t_start))


def trial_settings(args):
  """The :class:`capjax.balance.simulate.Settings` of :func:`add_trial_arguments`' options."""
  from capjax.balance import simulate as sim
  d = sim.Settings()
  return sim.Settings(dt=args.dt, max_time=args.max_time, chunk=args.chunk,
                      qp_stages=args.qp_stages or d.qp_stages,
                      max_unsolved=args.max_unsolved or d.max_unsolved, qp_solver=args.qp_solver or d.qp_solver,
                      active_set=d.active_set._replace(threads=args.qp_threads))


def states_cache_path(out: Path, setting: str, start: int, n: int, seed: int) -> Path:
  """Where a pausable run keeps the states it sampled (``<part>.states_<n>_<seed>.npz``), so a resumed call does
  not sample them again; :func:`saved_parts` skips it."""
  part = part_path(out, setting, start)
  return part.with_name(f"{part.stem}.states_{n}_{seed}.npz")


def part_states(setting: str, scene: str, args):
  """States ``args.start .. args.start + args.n - 1`` of ``scene``: loaded from ``args.states`` or sampled.

  With ``--pause-after``, sampled states are also saved in ``--out`` (:func:`states_cache_path`) and a later
  call of the same command loads them.
  """
  from capjax.balance import sampling
  path = args.states / f"initial_{scene}.npz" if args.states else None
  cache = states_cache_path(args.out, setting, args.start, args.n, args.seed) if args.pause_after is not None else None
  take = lambda st: sampling.take_states(st, slice(args.start, args.start + args.n))
  t0 = time.perf_counter()
  if path and path.exists():
    states = take(sampling.load_initial_states(path))
  elif cache and cache.exists():
    states = sampling.load_initial_states(cache)
  else:
    states = take(sampling.sample_initial_states(scene, args.start + args.n, seed=args.seed, workers=args.workers))
    if cache:
      sampling.save_initial_states(cache, states)
  if states.qpos.shape[0] < args.n:
    raise SystemExit(f"[{setting}] only {states.qpos.shape[0]} states from index {args.start} in {path}")
  print(f"[{setting}] states {args.start}..{args.start + args.n - 1} in {time.perf_counter() - t0:.1f} s", flush=True)
  return states
