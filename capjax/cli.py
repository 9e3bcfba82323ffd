"""The ``capjax`` command line.

Subcommands:

* ``capjax label`` (no arguments): the paper's push-recovery experiment on the
  built-in humanoid (:func:`capjax.mjx.experiment.run_experiment`): push it
  ``--rollouts`` times in ``--scene`` (default ``flat``, 300 rollouts), simulate
  each push in MJX for ``--duration`` seconds, label every recorded state with
  :func:`capjax.capturability` and the two capture-point baselines, and write
  the labelled dataset (``labels.npz`` + ``README.txt``), a summary
  (``summary.txt``, ``summary.json``, also printed) and plots (margin over time,
  ROC of the t=0 margin, lead-time histogram) into ``--out`` (default ``out``).
* ``capjax label --contacts {2,3,4} --n N --out DIR``: random multi-contact
  states (:func:`capjax.scenarios.random_multi_contact`) instead, judged by the
  engine and the baselines, written as ``labels.npz`` + ``README.txt`` (any of
  ``--contacts``, ``--n``, ``--coplanar``, ``--mu`` selects this job; it needs
  ``--n`` and ``--out``; ``--contacts`` defaults to 2).

Run ``capjax COMMAND --help`` for the options. :func:`main` takes the argument
list (``sys.argv[1:]`` when ``None``) and returns the exit code; bad arguments
end in argparse's usual error (exit status 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import math
import os
import re
import shlex
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import jax
import numpy as np

from capjax import configure_cpu, scenarios
from capjax._progress import Progress
from capjax import baselines
from capjax.batching import capturability_chunked, map_chunked
from capjax.sharding import label_sharded
from capjax.types import GRAVITY, CentroidalState, Contacts, Result, Status

QUANTILES = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)

#: The environment variable that gives ``--compile-cache`` its default (off when unset: see use_compile_cache).
COMPILE_CACHE_ENV = "CAPJAX_COMPILE_CACHE"

#: The humanoid's scenes (the same names as capjax.mjx.SCENES, which imports mujoco; the CLI
#: imports it only when the humanoid job runs).
HUMANOID_SCENES = ("flat", "tilted", "wall_hand", "two_hands")

#: Defaults of the humanoid job (``capjax label`` without arguments).
HUMANOID_DEFAULTS = {"scene": "flat", "rollouts": 300, "push_min": 0.0, "push_max": 1.5, "duration": 1.5,
                     "record_every": 5, "batch": 100, "out": Path("out")}

#: Options of each job (their dests); giving one of the other job's is an error.
RANDOM_OPTIONS = ("contacts", "coplanar", "n", "mu")
HUMANOID_OPTIONS = ("scene", "rollouts", "push_max", "push_min", "duration", "record_every")


# ---------------------------------------------------------------------------
# Argument types: argparse turns their ArgumentTypeError into a usage error.
# ---------------------------------------------------------------------------
def _int_at_least(lo: int) -> Callable[[str], int]:
  def parse(text: str) -> int:
    try:
      value = int(text)
    except ValueError:
      raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < lo:
      raise argparse.ArgumentTypeError(f"must be >= {lo}, got {value}")
    return value

  return parse


def _nonnegative_float(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
  if not (math.isfinite(value) and value >= 0):
    raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
  return value


def _positive_float(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
  if not (math.isfinite(value) and value > 0):
    raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
  return value


def build_parser() -> argparse.ArgumentParser:
  """The argument parser of ``capjax`` (one subparser per command)."""
  parser = argparse.ArgumentParser(prog="capjax", description=__doc__.splitlines()[0])
  parser.add_argument("--version", action="version", version=f"capjax {_version()}")
  commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

  label = commands.add_parser(
      "label", help="label states with their capturability: pushed humanoid rollouts (default) or random states",
      description="Without arguments: push the built-in humanoid --rollouts times in --scene, simulate each push "
      "in MJX, label every recorded state with capjax.capturability and the capture-point baselines, and write "
      "OUT/labels.npz, OUT/README.txt, OUT/summary.{txt,json} and plots into OUT (default: out). "
      "With --contacts / --n: label N random multi-contact states instead, written to OUT/labels.npz and "
      "OUT/README.txt (--n and --out required).")
  sim = label.add_argument_group("humanoid rollouts (the default job)")
  sim.add_argument("--scene", choices=HUMANOID_SCENES, default=None,
                   help=f"scene of the built-in humanoid (default: {HUMANOID_DEFAULTS['scene']})")
  sim.add_argument("--rollouts", type=_int_at_least(1), default=None, metavar="R",
                   help=f"number of pushes (default: {HUMANOID_DEFAULTS['rollouts']})")
  sim.add_argument("--push-max", type=_positive_float, default=None, metavar="V",
                   help="largest CoM speed right after a push [m/s]; speeds are uniform in [push-min, push-max] "
                        f"(default: {HUMANOID_DEFAULTS['push_max']})")
  sim.add_argument("--push-min", type=_nonnegative_float, default=None, metavar="V",
                   help=f"smallest CoM speed after a push [m/s] (default: {HUMANOID_DEFAULTS['push_min']})")
  sim.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                   help=f"simulated time after each push [s] (default: {HUMANOID_DEFAULTS['duration']})")
  sim.add_argument("--record-every", type=_int_at_least(1), default=None, metavar="STEPS",
                   help="label one state every STEPS simulation steps of 2 ms "
                        f"(default: {HUMANOID_DEFAULTS['record_every']}, i.e. every 10 ms)")
  sim.add_argument("--no-plots", dest="plots", action="store_false", help="skip the PNG plots")
  sim.add_argument("--no-speed-margin", dest="speed_margin", action="store_false",
                   help="skip capjax.speed_margin at the pushes (a row of the summary; about 7 engine calls a state)")
  sim.add_argument("--all-cpus", action="store_true",
                   help="do not pin the process to one CPU core (on CPU it is pinned by default: a multi-threaded "
                        "XLA:CPU process running MJX rollouts was seen to hang; see capjax.mjx.experiment)")
  rand = label.add_argument_group("random states (--contacts / --n)")
  # None: not given, so that any of these can select the random-states job.
  rand.add_argument("--contacts", type=int, choices=(2, 3, 4), default=None,
                    help="number of rectangular contacts (4 corner points each) (default: 2)")
  rand.add_argument("--coplanar", action="store_true", default=None, help="all contacts flat on the ground z = 0")
  rand.add_argument("--n", type=_int_at_least(1), default=None, metavar="N", help="number of states (required)")
  rand.add_argument("--mu", type=_positive_float, default=None, help="friction coefficient (default: 0.5)")
  common = label.add_argument_group("both jobs")
  common.add_argument("--out", type=Path, default=None, metavar="DIR",
                      help="output directory, created if needed (default for the humanoid job: "
                           f"{HUMANOID_DEFAULTS['out']}; required with --n)")
  common.add_argument("--seed", type=_int_at_least(0), default=0, help="PRNG seed (default: 0)")
  precision = common.add_mutually_exclusive_group()
  precision.add_argument("--float32", dest="dtype", action="store_const", const="float32",
                         help="generate (simulate) and label in float32")
  precision.add_argument("--float64", dest="dtype", action="store_const", const="float64",
                         help="generate (simulate) and label in float64 (default)")
  common.add_argument("--batch", type=_int_at_least(1), default=None, metavar="B",
                      help="states per engine call (random states, default: 10000), or rollouts per simulation "
                           f"and labelling call (humanoid, default: {HUMANOID_DEFAULTS['batch']}); one compilation "
                           "serves every chunk")
  common.add_argument("--no-baselines", dest="baselines", action="store_false",
                      help="skip the two capture-point baseline margins (columns cp_margin_*)")
  common.add_argument("--progress", choices=("auto", "always", "never"), default="auto",
                      help="progress bar on stderr: auto = only when stderr is a terminal (default: auto)")
  common.add_argument("--compile-cache", default=os.environ.get(COMPILE_CACHE_ENV, "none"), metavar="DIR",
                      help="keep the compiled programs in DIR (JAX's persistent compilation cache): a later run with "
                           "the same shapes loads them instead of compiling again; 'none' = off (default: $"
                           f"{COMPILE_CACHE_ENV}, else none)")
  label.set_defaults(func=_label, dtype="float64")
  return parser


def use_compile_cache(directory) -> Optional[Path]:
  """Points JAX's persistent compilation cache at ``directory`` (``None`` or ``"none"``: leaves it as it is).

  The engine's first call at a batch shape is mostly compilation (10-25 s on
  a 2-core CPU); with the cache a later process loads the program instead
  (docs/benchmarks.md, item 16). Off unless asked for: with a cache on, test
  workers of this project aborted inside XLA:CPU's ``executable.serialize()``
  three times in one run (jax 0.10.2; README, "Set up and run"). JAX reads the
  setting at its first compilation, so this must run before anything is compiled.

  Returns:
    The cache directory in use, or ``None``.
  """
  if directory is None or str(directory).lower() == "none":
    return None
  path = Path(directory).expanduser()
  jax.config.update("jax_compilation_cache_dir", str(path))
  return path


def main(argv: Optional[Sequence[str]] = None) -> int:
  """Runs the ``capjax`` command line on ``argv`` and returns the exit code."""
  argv = sys.argv[1:] if argv is None else list(argv)
  # A program of its own, so the process-wide XLA:CPU options are its to set (before JAX runs anything):
  # the small-loop option, and one CPU device per core, over which label_arrays spreads a batch.
  configure_cpu(devices=os.cpu_count() or 1)
  parser = build_parser()
  args = parser.parse_args(argv)
  args.argv = argv  # recorded in the outputs
  if hasattr(args, "compile_cache"):
    use_compile_cache(args.compile_cache)
  if args.command == "label":
    resolve_label_job(args, parser)
  return args.func(args)


def resolve_label_job(args: argparse.Namespace, parser: argparse.ArgumentParser) -> argparse.Namespace:
  """Picks the ``label`` job (``args.job``: ``"humanoid"`` or ``"random"``) and fills in its defaults.

  Any random-state option (``--contacts``, ``--n``, ``--coplanar``, ``--mu``)
  selects the random-states job, which needs ``--n`` and ``--out``; otherwise the
  humanoid job runs. Mixing the two jobs' options is a usage error (exit 2).
  """
  given = lambda names: [n for n in names if getattr(args, n) is not None]
  flag = lambda name: "--" + name.replace("_", "-")
  random_given, humanoid_given = given(RANDOM_OPTIONS), given(HUMANOID_OPTIONS)
  if random_given and humanoid_given:
    parser.error(f"{', '.join(map(flag, humanoid_given))} (humanoid rollouts) cannot be combined with "
                 f"{', '.join(map(flag, random_given))} (random states)")
  if random_given and (args.plots is False or args.all_cpus or args.speed_margin is False):
    parser.error("--no-plots, --no-speed-margin and --all-cpus belong to the humanoid job")
  if random_given:
    args.job = "random"
    missing = [f for f, v in (("--n", args.n), ("--out", args.out)) if v is None]
    if missing:
      parser.error(f"the random-states job (--contacts / --n) needs {' and '.join(missing)}")
    args.contacts = 2 if args.contacts is None else args.contacts
    args.coplanar = bool(args.coplanar)
    args.mu = 0.5 if args.mu is None else args.mu
    args.batch = 10000 if args.batch is None else args.batch
  else:
    args.job = "humanoid"
    for name in HUMANOID_OPTIONS + ("batch", "out"):
      if getattr(args, name) is None:
        setattr(args, name, HUMANOID_DEFAULTS[name])
    if args.push_min > args.push_max:
      parser.error(f"--push-min ({args.push_min}) must be <= --push-max ({args.push_max})")
  return args


# ---------------------------------------------------------------------------
# capjax label
# ---------------------------------------------------------------------------
@dataclasses.dataclass
class LabelTiming:
  """Wall-clock times of one ``label`` run [s]."""

  generation: float = 0.0
  first_chunk: float = 0.0  # includes the compilation
  rest: float = 0.0  # the other chunks: compiled already
  n_first: int = 0  # states in the first chunk
  n_rest: int = 0
  baselines: float = 0.0  # the two capture-point margins, compilation included
  total: float = 0.0


def _to_numpy(tree) -> dict:
  """The fields of a flat dataclass pytree as NumPy arrays (``None`` fields dropped)."""
  return {f.name: np.asarray(getattr(tree, f.name)) for f in dataclasses.fields(tree)
          if getattr(tree, f.name) is not None}


def flatten_state(state: CentroidalState) -> dict:
  """The arrays of ``state`` under the ``labels.npz`` input keys."""
  out = {k: v for k, v in _to_numpy(state).items() if k != "contacts"}
  out.update(_to_numpy(state.contacts))
  return out


def label_arrays(inputs: dict, batch: int, progress: Optional[Progress] = None,
                 timing: Optional[LabelTiming] = None) -> dict:
  """Runs :func:`capjax.capturability` over ``inputs`` in chunks of ``batch`` states.

  Every chunk has the same shape, so the engine compiles once: the last chunk
  is padded to full size with copies of the last state, and the padding is
  dropped from the outputs. (Copies of a state already in the batch cannot make
  the vmapped loop, whose length is set by its slowest lane, run longer.)

  Args:
    inputs: NumPy arrays under the keys of :func:`flatten_state`, leading dim
      ``N``.
    batch: the chunk size; ``min(batch, N)`` is used.
    progress: advanced by the number of real states of each chunk.
    timing: if given, its ``first_chunk`` / ``rest`` fields are filled in.

  Returns:
    Every :class:`capjax.Result` field as a NumPy array with leading dim ``N``.
  """
  def record(start: int, real: int, seconds: float) -> None:
    if timing is None:
      return
    if start == 0:
      timing.first_chunk, timing.n_first = seconds, real
    else:
      timing.rest += seconds
      timing.n_rest += real

  contacts = Contacts(points=inputs["points"], normals=inputs["normals"], mu=inputs["mu"], mask=inputs["mask"],
                      tangents=inputs.get("tangents"))
  devices = jax.local_device_count()
  if devices == 1:
    res = capturability_chunked(inputs["com"], inputs["com_vel"], contacts, inputs["mass"], GRAVITY,
                                chunk_size=batch, progress=progress or False, on_chunk=record)
  else:
    # Every device (one per CPU core: main() asks for them) judges its slice of each batch; the labels are
    # bitwise those of one device (capjax.label_sharded).
    res = label_sharded(inputs["com"], inputs["com_vel"], contacts, inputs["mass"], GRAVITY,
                        chunk_size=max(1, batch // devices), progress=progress or False, on_chunk=record)
  return _to_numpy(res)


#: The baseline columns of labels.npz and what they hold.
BASELINE_DOCS = {
    "cp_margin_convex_hull": "``(...)`` signed distance [m] from the capture point (eq. 14, CoM height over the "
                             "mean height of the active contacts) to the boundary of the convex hull of the "
                             "contact points' ground projection, positive inside (the paper's first baseline).",
    "cp_margin_support_polygon": "``(...)`` signed distance [m] from the capture point to the boundary of the "
                                 "multi-contact support polygon (Bretl & Lall), positive inside (the paper's "
                                 "second baseline).",
}


@jax.jit
def _baseline_margins(com, com_vel, points, normals, mu, mask, tangents=None):
  c = Contacts(points=points, normals=normals, mu=mu, mask=mask, tangents=tangents)
  return {f"cp_margin_{region}": baselines.capture_point_margin(com, com_vel, c, region, GRAVITY)
          for region in baselines.REGIONS}


def baseline_arrays(inputs: dict, batch: int, progress: Optional[Progress] = None) -> dict:
  """The two capture-point baseline margins of every state, in chunks of ``batch``."""
  keys = ("com", "com_vel", "points", "normals", "mu", "mask", "tangents")
  return map_chunked(_baseline_margins, {k: inputs[k] for k in keys if k in inputs}, chunk_size=batch,
                     progress=progress or False)


def status_names(status: np.ndarray) -> np.ndarray:
  """The :class:`capjax.Status` name of each code (``"UNKNOWN"`` for any other value)."""
  status = np.asarray(status)
  top = max(Status)
  names = [s.name for s in Status] + ["UNKNOWN"]
  table = np.full(top + 2, "UNKNOWN", dtype=f"<U{max(map(len, names))}")  # the last entry: out of range
  for s in Status:
    table[s] = s.name
  return table[np.where((status >= 0) & (status <= top), status, top + 1)]


def summarize(outputs: dict, timing: LabelTiming) -> str:
  """The summary table printed by ``capjax label``."""
  n = len(outputs["status"])
  names = outputs["status_name"]
  lines = [f"{'status':<24}{'count':>10}{'share':>9}"]
  for s in Status:
    count = int(np.sum(names == s.name))
    lines.append(f"{s.name:<24}{count:>10}{100.0 * count / n:>8.1f}%")
  lines.append(f"{'total':<24}{n:>10}{100.0:>8.1f}%")
  lines.append("")
  header = "".join(f"{'min' if q == 0 else 'max' if q == 1 else f'{100 * q:g}%':>10}" for q in QUANTILES)
  lines.append(f"{'margin quantiles':<28}{header}")
  for title, sel in (("capturable [m/s^2]", outputs["capturable"]), ("not capturable [m/s]", ~outputs["capturable"])):
    m = outputs["margin"][sel]
    row = "".join(f"{q:>10.4g}" for q in np.quantile(m, QUANTILES)) if m.size else f"{'-':>10}" * len(QUANTILES)
    lines.append(f"{f'{title} (n={m.size})':<28}{row}")
  for key in BASELINE_DOCS:
    if key in outputs:
      m = outputs[key]
      agree = np.mean((m > 0) == outputs["capturable"])
      lines.append(f"{key + ' [m]':<28}" + "".join(f"{q:>10.4g}" for q in np.quantile(m, QUANTILES))
                   + f"   sign agrees with the label: {100 * agree:.1f}%")
  lines.append("")
  lines.append(f"generation: {timing.generation:.2f} s")
  lines.append(f"first chunk: {timing.n_first} states in {timing.first_chunk:.2f} s (includes compilation)")
  if timing.n_rest:
    lines.append(f"labelling: {timing.n_rest / timing.rest:,.0f} states/s ({timing.n_rest} states in "
                 f"{timing.rest:.2f} s; excludes generation and the first chunk's compilation)")
  else:
    lines.append(f"labelling: {timing.n_first / timing.first_chunk:,.0f} states/s (a single chunk: this rate "
                 "includes compilation; use a smaller --batch for a compiled-only rate)")
  if "cp_margin_convex_hull" in outputs:
    lines.append(f"baselines (capture-point margins): {timing.baselines:.2f} s, compilation included")
  lines.append(f"total: {timing.total:.2f} s")
  return "\n".join(lines)


def _attribute_docs(cls) -> dict:
  """``name -> text`` from the ``Attributes:`` section of a Google-style docstring.

  ``capjax.types`` documents every field (meaning, shape, unit) there, so the
  README is written from it rather than from a copy that could drift.
  ``a, b: text`` entries document both names.
  """
  doc = inspect.cleandoc(cls.__doc__ or "")
  section = doc.split("Attributes:", 1)[1] if "Attributes:" in doc else ""
  docs, names = {}, []
  for line in section.splitlines():
    m = re.match(r"^  ([\w, ]+):\s(.*)$", line)
    if m:
      names = [s.strip() for s in m.group(1).split(",")]
      for name in names:
        docs[name] = m.group(2).strip()
    elif line.startswith("    ") and names:
      for name in names:
        docs[name] += " " + line.strip()
    elif line.strip():  # the section ended
      break
  return docs


def _member_docs(enum_cls) -> dict:
  """``name -> text`` of the ``#:`` comments above each member of an enum."""
  docs, comment = {}, []
  for line in inspect.getsource(enum_cls).splitlines():
    line = line.strip()
    if line.startswith("#:"):
      comment.append(line[2:].strip())
    elif (m := re.match(r"^(\w+)\s*=", line)) and comment:
      docs[m.group(1)] = " ".join(comment)
      comment = []
  return docs


def readme_text(arrays: dict, settings: dict) -> str:
  """``README.txt`` for ``labels.npz``: every key with its dtype, shape and meaning."""
  docs = {**_attribute_docs(CentroidalState), **_attribute_docs(Contacts), **_attribute_docs(Result)}
  docs.update(BASELINE_DOCS)
  docs["status_name"] = "``(...)`` str: the :class:`capjax.Status` name of ``status`` (see below)."
  docs["gravity"] = "``(3,)`` the gravity acceleration used [m/s^2]."
  docs["settings"] = "``()`` str: JSON of the generation settings (the table at the top)."
  n = settings["n"]
  out = [
      "labels.npz: zero-step capturability labels (capjax, after Del Prete, Tonneau & Mansard, T-RO 2018)",
      "",
      f"Produced by: {settings['command']}",
      f"capjax {settings['capjax_version']}, jax {settings['jax_version']}",
      "",
      "Settings:",
      *(f"  {k}: {v}" for k, v in settings.items() if k not in ("command", "capjax_version", "jax_version")),
      "",
      f"N = {n} states; K = contact-point slots (4 corners per rectangular contact). Shapes below are the",
      "stored ones; in the descriptions (taken from capjax.types) '...' stands for the leading N.",
      "Load with numpy.load('labels.npz'); no pickle is needed.",
      "",
      "Keys:",
  ]
  for key, value in arrays.items():
    out.append(f"  {key}  {value.dtype}  {tuple(value.shape)}")
    out.append(f"      {docs.get(key, '(undocumented)')}")
  out += ["", "Status codes (status -> status_name):"]
  member_docs = _member_docs(Status)
  for s in Status:
    out.append(f"  {int(s):>2} {s.name}: {member_docs.get(s.name, '')}")
  return "\n".join(out) + "\n"


def _version() -> str:
  try:
    from importlib.metadata import version
    return version("capjax")
  except Exception:  # not installed (running from a source tree)
    return "unknown"


def _label(args: argparse.Namespace) -> int:
  """``capjax label``: the humanoid job or the random-states job (see :func:`resolve_label_job`)."""
  if getattr(args, "job", "random") == "humanoid":
    return _label_humanoid(args)
  return _label_random(args)


def _label_humanoid(args: argparse.Namespace) -> int:
  """``capjax label`` (humanoid): push, simulate, label, write, summarize."""
  if not args.all_cpus:
    # Before the first JAX computation (and the first mujoco.mjx import that builds arrays).
    from capjax.mjx.experiment import pin_to_one_cpu
    pin_to_one_cpu()
  from capjax.mjx import experiment
  float64 = args.dtype == "float64"
  enabled = {"auto": None, "always": True, "never": False}[args.progress]
  command = shlex.join(["capjax", *args.argv])
  with jax.enable_x64(float64):
    with Progress(args.rollouts, f"{args.scene} rollouts", unit="rollouts", enabled=enabled) as bar:
      exp = experiment.run_experiment(args.scene, args.rollouts, (args.push_min, args.push_max), args.duration,
                                      args.seed, record_every=args.record_every, batch=args.batch,
                                      baselines="all" if args.baselines else "none", progress=bar)
    if args.speed_margin:
      # The speed margin at each push (capjax.speed_margin: about 7 engine evaluations per state), a row of the
      # summary's table beside the paper's margin and the capture-point margins.
      experiment.add_speed_margin(exp)
  paths = experiment.write_outputs(exp, args.out, command=command, plots=args.plots)
  print(experiment.summary_text(exp.summary))
  print("wrote " + ", ".join(str(p) for p in paths))
  return 0


def _label_random(args: argparse.Namespace) -> int:
  """``capjax label --contacts / --n``: generate, label, write, summarize."""
  t_start = time.perf_counter()
  n_contacts = args.contacts
  float64 = args.dtype == "float64"
  out_dir: Path = args.out
  out_dir.mkdir(parents=True, exist_ok=True)
  settings = {
      "command": shlex.join(["capjax", *args.argv]),
      "capjax_version": _version(),
      "jax_version": jax.__version__,
      "n": args.n,
      "n_contacts": n_contacts,
      "coplanar": args.coplanar,
      "mu": args.mu,
      "seed": args.seed,
      "dtype": args.dtype,
      "batch": args.batch,
      "devices": jax.local_device_count(),
      "gravity": list(GRAVITY),
      "generator": "capjax.scenarios.random_multi_contact(jax.random.PRNGKey(seed), n, n_contacts, coplanar, mu)",
  }
  timing = LabelTiming()
  # float64 needs x64 from the creation of the first array on; the context
  # restores the caller's setting (main() may be called in-process, e.g. by tests).
  with jax.enable_x64(float64):
    dtype = np.float64 if float64 else np.float32
    t0 = time.perf_counter()
    state = scenarios.random_multi_contact(jax.random.PRNGKey(args.seed), args.n, n_contacts,
                                          coplanar=args.coplanar, mu=args.mu, dtype=dtype)
    inputs = flatten_state(jax.block_until_ready(state))
    timing.generation = time.perf_counter() - t0
    enabled = {"auto": None, "always": True, "never": False}[args.progress]
    with Progress(args.n, "label", unit="states", enabled=enabled) as bar:
      outputs = label_arrays(inputs, args.batch, bar, timing)
    if args.baselines:
      t0 = time.perf_counter()
      with Progress(args.n, "baselines", unit="states", enabled=enabled) as bar:
        outputs.update(baseline_arrays(inputs, args.batch, bar))
      timing.baselines = time.perf_counter() - t0
  outputs["status_name"] = status_names(outputs["status"])
  arrays = {**inputs, "gravity": np.asarray(GRAVITY, dtype), **outputs, "settings": np.array(json.dumps(settings))}
  np.savez_compressed(out_dir / "labels.npz", **arrays)
  (out_dir / "README.txt").write_text(readme_text(arrays, settings))
  timing.total = time.perf_counter() - t_start
  print(summarize(outputs, timing))
  print(f"wrote {out_dir / 'labels.npz'} and {out_dir / 'README.txt'}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
