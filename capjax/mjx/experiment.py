"""The paper's push-recovery experiment (Sec. V-B, V-C) on the built-in humanoid, as a library function.

:func:`run_experiment` pushes the humanoid of one scene ``n_rollouts`` times
(random velocity changes that keep the contact points still, CoM speed uniform
in ``push_range``), simulates each push in MJX for ``duration`` seconds under the
PD posture controller (:mod:`capjax.mjx.rollout`), and labels every recorded
state (one every ``record_every`` steps) with :func:`capjax.capturability` and
the two capture-point baselines. It returns the labelled dataset (NumPy arrays),
a summary (fall rate, AUC of each predictor's margin at the push against the
simulated outcome, lead times) and the wall-clock time of each stage.
:func:`write_outputs` saves them with the plots (margin over time of sample
rollouts, ROC of the t=0 margins, lead-time histogram); ``capjax label`` runs
both.

:func:`measure_throughput` times the stages at one batch size: ``mjx.step``
alone (controller included), the rollout with its state extraction, the engine
and the baselines on the recorded states.

**One CPU core per process.** On this project's 2-core machine (jax / jaxlib
0.10.2) a multi-threaded XLA:CPU process running MJX rollouts regularly hung
forever: every worker thread idle, the main thread in ``block_until_ready``
(16 of 16 runs of 40 rollout calls hung within a few calls, with or without
``--xla_cpu_multi_thread_eigen=false`` or ``jax_cpu_enable_async_dispatch=False``;
0 of 3 pinned to one core). :func:`pin_to_one_cpu`, called before JAX starts its
CPU backend, avoids it, and one pinned process was no slower per rollout than an
unpinned one there. Use several processes to use several cores
(``scripts/mjx_experiment.py`` does).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

import capjax
from capjax import baselines as cp_baselines
from capjax import metrics
from capjax._progress import Progress
from capjax.mjx import rollout, scenes
from capjax.types import Config, Status

#: Names of the three margins compared (the summary's keys), in table order.
PREDICTORS = ("capjax", "cp_convex_hull", "cp_support_polygon")

#: Legend titles of :data:`PREDICTORS`.
PREDICTOR_TITLES = {"capjax": "capjax", "cp_convex_hull": "CP convex hull",
                    "cp_support_polygon": "CP support polygon", "speed_margin": "speed margin"}


# ---------------------------------------------------------------------------
# Settings and results
# ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Settings:
  """Everything that defines one experiment (JSON-serializable).

  Attributes:
    scene: one of :data:`capjax.mjx.SCENES`.
    n_rollouts: number of pushes.
    push_range: ``(min, max)`` CoM speed right after the push [m/s]; drawn uniformly,
      then shrunk where a joint would exceed its velocity limit.
    duration: simulated time after the push [s].
    seed: PRNG seed of the pushes (the same seed gives the same pushes whatever ``batch``).
    record_every: record (and label) one state every this many steps of 2 ms.
    batch: rollouts per compiled call (the last call is padded).
    max_contacts: contact capacity ``K`` of the labelled states.
    baselines: capture-point margins at ``"all"`` records, the ``"push"`` record, or ``"none"``.
    slide_limit, min_base_height, height_drop, settle_speed: see
      :func:`capjax.mjx.rollout.label_rollout`.
  """

  scene: str = "flat"
  n_rollouts: int = 300
  push_range: Tuple[float, float] = (0.0, 1.5)
  duration: float = 1.5
  seed: int = 0
  record_every: int = 5
  batch: int = 100
  max_contacts: int = 12
  baselines: str = "all"
  slide_limit: float = 0.1
  min_base_height: float = 0.5
  height_drop: float = 0.1
  settle_speed: float = 0.01


@dataclasses.dataclass
class Timing:
  """Wall-clock seconds of one experiment's stages (each call timed to ``block_until_ready``).

  ``*_first`` is the first batch (compilation included), ``*_rest`` the sum over
  the other batches; the rates in :func:`summarize` use the rest (or the first
  batch when there is only one).
  """

  setup: float = 0.0
  sim_first: float = 0.0
  sim_rest: float = 0.0
  engine_first: float = 0.0
  engine_rest: float = 0.0
  baselines_first: float = 0.0
  baselines_rest: float = 0.0
  n_batches: int = 0
  total: float = 0.0


@dataclasses.dataclass
class Experiment:
  """What :func:`run_experiment` returns.

  Attributes:
    settings: the :class:`Settings`.
    arrays: the labelled dataset, NumPy arrays, documented in :data:`ARRAY_DOCS`.
    summary: :func:`summarize`'s dict (JSON-serializable).
    timing: the :class:`Timing`.
  """

  settings: Settings
  arrays: Dict[str, np.ndarray]
  summary: Dict[str, Any]
  timing: Timing


#: Every key of :attr:`Experiment.arrays` (and of ``labels.npz``): shape, unit, meaning.
#: ``n`` rollouts, ``T`` records, ``K`` contact slots.
ARRAY_DOCS = {
    "time": "(T,) time of each record after the push [s]; record 0 is the pushed start.",
    "qvel0": "(n, nv) the pushed generalized velocity (MuJoCo's qvel) of each rollout.",
    "push_speed": "(n,) CoM speed right after the push [m/s].",
    "com": "(n, T, 3) CoM position [m].",
    "com_vel": "(n, T, 3) CoM velocity [m/s].",
    "mass": "(n, T) robot mass [kg].",
    "points": "(n, T, K, 3) active robot-environment contact points [m] (inactive slots 0).",
    "normals": "(n, T, K, 3) contact normals, from the environment into the robot.",
    "mu": "(n, T, K) friction coefficients.",
    "mask": "(n, T, K) bool: the slot holds an active contact.",
    "n_dropped": "(n, T) active contacts beyond the capacity K (not seen by the engine).",
    "base_height": "(n, T) height of the pelvis [m].",
    "slide": "(n, T) largest displacement of the start's contact points [m].",
    "speed": "(n, T) norm of the generalized velocity qvel (m/s and rad/s mixed, the paper's ||v||).",
    "margin": "(n, T) capjax margin: >= 0 capturable [m/s^2], <= 0 not [m/s] (see capjax.Result).",
    "capturable": "(n, T) bool, capjax's verdict.",
    "status": "(n, T) int, capjax.Status code of each state.",
    "cp_margin_convex_hull": "(n, T) capture point's signed distance to the contacts' convex hull [m], "
                             "positive inside; nan where not computed.",
    "cp_margin_support_polygon": "(n, T) capture point's signed distance to the support polygon [m], "
                                 "positive inside; nan where not computed.",
    "speed_margin": "(n,) capjax.speed_margin at the push (record 0) [m/s]: >= 0 capturable (how much faster along "
                    "the CoM velocity), < 0 not (how much slower); only where add_speed_margin ran.",
    "fell": "(n,) bool, the simulated outcome: a start contact point slid > slide_limit, or the pelvis "
            "went below min_base_height, or the simulation diverged, at some record.",
    "fall_time": "(n,) time of the first fallen record [s], inf without a fall.",
    "fall_cause": "(n,) int8 bits: 1 slide, 2 base height, 4 diverged (at the fall record); 0 no fall.",
    "settled": "(n,) bool: no fall and ||qvel|| < settle_speed at the last record (the paper's stop test).",
    "capturable_at_push": "(n,) bool, capjax's verdict at record 0.",
    "lead_time": "(n,) how long before the fall capjax's margin went and stayed <= 0 [s] (nan: no fall; "
                 "0: not warning at the fall).",
    "height_lead_time": "(n,) the same for the CoM-height heuristic (CoM > height_drop below its start) [s].",
    "cp_lead_time_convex_hull": "(n,) the same for cp_margin_convex_hull <= 0 [s] (baselines='all' only).",
    "cp_lead_time_support_polygon": "(n,) the same for cp_margin_support_polygon <= 0 [s] (baselines='all' only).",
}


# ---------------------------------------------------------------------------
# One CPU core per process
# ---------------------------------------------------------------------------
_ACCELERATOR_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin",
                        "libtpu")


def pin_to_one_cpu(cpu: Optional[int] = None) -> Optional[int]:
  """Restricts this process to one CPU core, if that can still help; returns the core or ``None``.

  Call it before JAX runs anything in the process (XLA sizes its thread pools
  from the affinity when it starts; called later, the pools keep their size).
  It acts only where no accelerator plugin is installed and ``JAX_PLATFORMS``
  does not ask for one, and more than one core is available. ``cpu`` picks the
  core (default: the first allowed one). See the module docstring for why.
  """
  if not hasattr(os, "sched_setaffinity"):
    return None
  platforms = os.environ.get("JAX_PLATFORMS", "")
  if platforms and platforms.split(",")[0].strip() != "cpu":
    return None
  if not platforms and any(importlib.util.find_spec(p) is not None for p in _ACCELERATOR_PLUGINS):
    return None
  allowed = sorted(os.sched_getaffinity(0))
  if len(allowed) < 2 and cpu is None:
    return None
  core = allowed[0] if cpu is None else int(cpu)
  os.sched_setaffinity(0, {core})
  return core


# ---------------------------------------------------------------------------
# The experiment
# ---------------------------------------------------------------------------
# Module-level jitted stages: their caches are shared by every experiment of the
# process (same shapes: one compilation for all scenes).
@jax.jit
def _baselines_all(state):
  return rollout.baseline_margins(state)


def _engine(state, config: Config):
  return capjax.capturability(state, config=config)


_engine = jax.jit(_engine, static_argnames=("config",))


def _pad(x: np.ndarray, size: int) -> np.ndarray:
  """``x`` with its leading dim padded to ``size`` by copies of its last row."""
  return x if len(x) == size else np.concatenate([x, np.repeat(x[-1:], size - len(x), axis=0)])


def _timed(fn, *args, **kwargs):
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn(*args, **kwargs))
  return out, time.perf_counter() - t0


def push_velocities(model: mujoco.MjModel, settings: Settings) -> np.ndarray:
  """``(n_rollouts, nv)`` the pushes of an experiment (a pure function of the settings)."""
  basis = rollout.push_basis(model)
  _, vadr = rollout.actuated_joints(model)
  lo, hi = settings.push_range
  v = rollout.sample_pushes(jax.random.PRNGKey(settings.seed), basis, settings.n_rollouts, hi,
                            scenes.joint_velocity_limits(model), vadr, min_com_speed=lo)
  return np.asarray(v)


def run_experiment(scene: str = "flat", n_rollouts: int = 300, push_range: Tuple[float, float] = (0.0, 1.5),
                   duration: float = 1.5, seed: int = 0, *, record_every: int = 5, batch: int = 100,
                   max_contacts: int = 12, baselines: str = "all", slide_limit: float = 0.1,
                   min_base_height: float = 0.5, height_drop: float = 0.1, settle_speed: float = 0.01,
                   config: Config = Config(), progress: bool | Progress = False) -> Experiment:
  """Pushes, simulates and labels ``n_rollouts`` rollouts of one scene (see the module docstring).

  Runs in the dtype JAX is set to (float64 under ``jax_enable_x64``), on the
  default device. Rollouts go ``batch`` at a time through one compiled
  simulation, one compiled engine call and one compiled baseline call on the
  ``(batch, T)`` recorded states, ``T = ceil(duration / (record_every * 2 ms))``.

  Args:
    scene: one of :data:`capjax.mjx.SCENES`.
    n_rollouts: number of pushes (>= 1).
    push_range: ``(min, max)`` CoM speed after the push [m/s].
    duration: simulated time after the push [s].
    seed: PRNG seed of the pushes.
    record_every: label one state every this many simulation steps.
    batch: rollouts per call; ``min(batch, n_rollouts)`` is used.
    max_contacts: contact capacity of the labelled states.
    baselines: capture-point margins at ``"all"`` records, ``"push"`` only, or ``"none"``.
    slide_limit, min_base_height, height_drop, settle_speed: the fall criterion and
      the predictors' thresholds, see :func:`capjax.mjx.rollout.label_rollout`.
    config: engine settings.
    progress: ``True`` for a progress bar on stderr (when a terminal), or a
      :class:`capjax._progress.Progress` advanced by rollouts.

  Returns:
    An :class:`Experiment`.
  """
  if baselines not in rollout.BASELINE_MODES:
    raise ValueError(f"baselines must be one of {rollout.BASELINE_MODES}, got {baselines!r}")
  if n_rollouts < 1 or batch < 1 or record_every < 1 or not duration > 0:
    raise ValueError("n_rollouts, batch and record_every must be >= 1 and duration > 0")
  lo, hi = float(push_range[0]), float(push_range[1])
  settings = Settings(scene=scene, n_rollouts=int(n_rollouts), push_range=(lo, hi), duration=float(duration),
                      seed=int(seed), record_every=int(record_every), batch=int(min(batch, n_rollouts)),
                      max_contacts=int(max_contacts), baselines=baselines, slide_limit=float(slide_limit),
                      min_base_height=float(min_base_height), height_drop=float(height_drop),
                      settle_speed=float(settle_speed))
  timing = Timing()
  t_start = time.perf_counter()
  model = scenes.load_scene(scene)
  qvel0 = push_velocities(model, settings)
  n_steps = max(1, int(round(duration / model.opt.timestep)))
  run = rollout.make_rollout(model, n_steps, record_every=record_every, max_contacts=max_contacts)
  timing.setup = time.perf_counter() - t_start
  b = settings.batch
  label_kw = dict(slide_limit=slide_limit, min_base_height=min_base_height, height_drop=height_drop,
                  settle_speed=settle_speed, baselines=baselines)
  parts: List[Dict[str, np.ndarray]] = []
  bar = Progress(n_rollouts, f"{scene} rollouts", unit="rollouts") if progress is True else (progress or None)
  try:
    for i, start in enumerate(range(0, n_rollouts, b)):
      real = min(b, n_rollouts - start)
      v = jnp.asarray(_pad(qvel0[start:start + real], b))
      traj, t_sim = _timed(run, v)
      res, t_eng = _timed(_engine, traj.state, config)
      t_base = 0.0
      cp = {}
      if baselines == "all":
        cp, t_base = _timed(_baselines_all, traj.state)
      elif baselines == "push":
        first = jax.tree_util.tree_map(lambda x: x[:, :1], traj.state)
        m0, t_base = _timed(_baselines_all, first)
        cp = {r: jnp.full(traj.slide.shape, jnp.nan, m.dtype).at[:, :1].set(m) for r, m in m0.items()}
      lab = rollout.label_rollout(traj, result=res, cp_margin=cp if baselines != "none" else None, **label_kw)
      flat = _flatten(traj, lab)
      times = np.asarray(flat.pop("time"))
      parts.append({k: np.asarray(x)[:real] for k, x in flat.items()})
      if i == 0:
        timing.sim_first, timing.engine_first, timing.baselines_first = t_sim, t_eng, t_base
      else:
        timing.sim_rest += t_sim
        timing.engine_rest += t_eng
        timing.baselines_rest += t_base
      timing.n_batches += 1
      if bar is not None:
        bar.update(real)
  finally:
    if progress is True and bar is not None:
      bar.close()
  arrays = {"time": times, "qvel0": qvel0, **{k: np.concatenate([p[k] for p in parts]) for k in parts[0]}}
  timing.total = time.perf_counter() - t_start
  exp = Experiment(settings=settings, arrays=arrays, summary={}, timing=timing)
  exp.summary = summarize(exp)
  return exp


def _flatten(traj: rollout.Trajectory, lab: rollout.Labels) -> Dict[str, jax.Array]:
  """The dataset keys of :data:`ARRAY_DOCS` (but ``qvel0``) from one batch."""
  s = traj.state
  out = {"time": traj.time, "push_speed": jnp.linalg.norm(s.com_vel[:, 0], axis=-1), "com": s.com,
         "com_vel": s.com_vel, "mass": s.mass, "points": s.contacts.points, "normals": s.contacts.normals,
         "mu": s.contacts.mu, "mask": s.contacts.mask, "n_dropped": traj.n_dropped,
         "base_height": traj.base_height, "slide": traj.slide, "speed": traj.speed,
         "margin": lab.result.margin, "capturable": lab.result.capturable, "status": lab.result.status,
         "fell": lab.fell, "fall_time": lab.fall_time, "fall_cause": lab.fall_cause, "settled": lab.settled,
         "capturable_at_push": lab.capturable_at_push, "lead_time": lab.lead_time,
         "height_lead_time": lab.height_lead_time}
  for region, m in lab.cp_margin.items():
    out[f"cp_margin_{region}"] = m
  for region, m in lab.cp_lead_time.items():
    out[f"cp_lead_time_{region}"] = m
  return out


# ---------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------
def t0_margins(arrays: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
  """``predictor -> (n,)`` each available margin at the push (record 0)."""
  out = {"capjax": arrays["margin"][:, 0]}
  for region in cp_baselines.REGIONS:
    key = f"cp_margin_{region}"
    if key in arrays and np.all(np.isfinite(arrays[key][:, 0])):
      out[f"cp_{region}"] = arrays[key][:, 0]
  if "speed_margin" in arrays:
    out["speed_margin"] = arrays["speed_margin"]
  return out


def push_states(arrays: Dict[str, np.ndarray]) -> capjax.CentroidalState:
  """The centroidal states at the push (record 0) of a dataset, batch ``(n,)``."""
  a = lambda k: jnp.asarray(arrays[k][:, 0])
  contacts = capjax.Contacts(points=a("points"), normals=a("normals"), mu=a("mu"), mask=a("mask"))
  return capjax.CentroidalState(com=a("com"), com_vel=a("com_vel"), mass=a("mass"), contacts=contacts)


def add_speed_margin(exp: Experiment, config: Config = Config()) -> Experiment:
  """Adds ``arrays["speed_margin"]`` (:func:`capjax.speed_margin` at the push) and redoes the summary.

  The summary's predictors then include ``speed_margin``; its evaluations per
  state are in ``summary["speed_margin_mean_evaluations"]``.
  """
  scores = metrics.speed_margin_scores(push_states(exp.arrays), exp.arrays["fell"], config=config)
  exp.arrays["speed_margin"] = scores["margin"]
  exp.summary = summarize(exp)
  exp.summary["speed_margin_mean_evaluations"] = scores["mean_evaluations"]
  return exp


def lead_times(arrays: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
  """``predictor -> (n_falls,)`` lead times [s] of the fallen rollouts (``height``: the heuristic)."""
  fell = arrays["fell"]
  out = {"capjax": arrays["lead_time"][fell], "height": arrays["height_lead_time"][fell]}
  for region in cp_baselines.REGIONS:
    key = f"cp_lead_time_{region}"
    if key in arrays:
      out[f"cp_{region}"] = arrays[key][fell]
  return out


def height_lead_times(arrays: Dict[str, np.ndarray], drop: float) -> np.ndarray:
  """``(n_falls,)`` lead times [s] of the CoM-height heuristic with threshold ``drop`` [m], from a dataset.

  The same rule as :func:`capjax.mjx.rollout.label_rollout` (warn where the CoM
  is more than ``drop`` below its start; the warning must hold from its onset to
  the fall record), so other thresholds can be compared without rerunning.
  """
  fell = arrays["fell"]
  t = arrays["time"]
  z = arrays["com"][fell][..., 2]
  warn = z < z[:, :1] - drop
  fall_idx = np.minimum(np.searchsorted(t, arrays["fall_time"][fell] - 1e-9), len(t) - 1)
  idx = np.arange(len(t))
  bad_after = np.where((idx[None, :] <= fall_idx[:, None]) & ~warn, idx[None, :], -1).max(axis=-1, initial=-1)
  onset = bad_after + 1
  return np.where(onset <= fall_idx, t[fall_idx] - t[np.minimum(onset, len(t) - 1)], 0.0)


def _rate(n: int, seconds: float) -> Optional[float]:
  return n / seconds if seconds > 0 else None


def summarize(exp: Experiment) -> Dict[str, Any]:
  """Fall rate, AUCs of the t=0 margins, ROC points at 0, lead times, statuses, timing."""
  a, s, tm = exp.arrays, exp.settings, exp.timing
  n, t = a["margin"].shape
  fell = a["fell"]
  both = 0 < fell.sum() < n
  predictors = {}
  for name, m in t0_margins(a).items():
    entry = {"auc": None, "false_alarm_at_0": None, "detection_at_0": None}
    if both:
      curve = metrics.roc(m, fell)
      entry.update(auc=metrics.auc(curve), false_alarm_at_0=curve.at_zero[0], detection_at_0=curve.at_zero[1])
    predictors[name] = entry
  leads = {}
  for name, x in lead_times(a).items():
    leads[name] = {"median": float(np.median(x)) if x.size else None,
                   "mean": float(np.mean(x)) if x.size else None,
                   "warned_share": float(np.mean(x > 0)) if x.size else None}
  status0 = {Status(int(c)).name: int(k) for c, k in zip(*np.unique(a["status"][:, 0], return_counts=True))}
  cause = a["fall_cause"]
  # the rates come from the compiled batches; with a single batch, from the first one
  rest = tm.n_batches > 1
  b = s.batch
  n_rest = (n - b) if rest else n
  sim_s = tm.sim_rest if rest else tm.sim_first
  eng_s = tm.engine_rest if rest else tm.engine_first
  base_s = tm.baselines_rest if rest else tm.baselines_first
  n_steps_per_rollout = t * s.record_every
  base_states = n_rest * (t if s.baselines == "all" else 1)
  return {
      "settings": dataclasses.asdict(s),
      "n_rollouts": int(n),
      "n_records": int(t),
      "record_dt": float(a["time"][1] - a["time"][0]) if t > 1 else None,
      "n_states_labelled": int(n * t),
      "n_fell": int(fell.sum()),
      "fall_rate": float(fell.mean()),
      "fall_causes": {"slide": int(np.sum(cause & rollout.FALL_SLIDE > 0)),
                      "base_height": int(np.sum(cause & rollout.FALL_HEIGHT > 0)),
                      "diverged": int(np.sum(cause & rollout.FALL_DIVERGED > 0))},
      "median_fall_time": float(np.median(a["fall_time"][fell])) if fell.any() else None,
      "n_settled": int(a["settled"].sum()),
      "capturable_at_push": float(a["capturable_at_push"].mean()),
      "status_at_push": status0,
      "max_dropped_contacts": int(a["n_dropped"].max()),
      "predictors": predictors,
      "lead_time": leads,
      "timing": {
          **dataclasses.asdict(tm),
          "rates_from": "batches 2.. (compiled)" if rest else "the only batch (compilation included)",
          "sim_env_steps_per_s": _rate(n_rest * n_steps_per_rollout, sim_s),
          "engine_states_per_s": _rate(n_rest * t, eng_s),
          "baselines_states_per_s": _rate(base_states, base_s) if s.baselines != "none" else None,
      },
  }


def _fmt(x, spec: str = ".3f", none: str = "-") -> str:
  return none if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


def summary_text(summary: Dict[str, Any]) -> str:
  """The summary as a plain-text table (what ``capjax label`` prints)."""
  st = summary["settings"]
  lines = [f"scene {st['scene']}: {summary['n_rollouts']} rollouts, push CoM speed "
           f"{st['push_range'][0]:g}-{st['push_range'][1]:g} m/s, {st['duration']:g} s simulated, "
           f"{summary['n_records']} records each ({summary['n_states_labelled']} states labelled)",
           f"fell: {summary['n_fell']} ({100 * summary['fall_rate']:.1f}%; causes: "
           + ", ".join(f"{k} {v}" for k, v in summary["fall_causes"].items())
           + f"), median fall time {_fmt(summary['median_fall_time'], '.2f')} s; settled: {summary['n_settled']}",
           f"capturable at the push: {100 * summary['capturable_at_push']:.1f}%  "
           + " ".join(f"{k} {v}" for k, v in summary["status_at_push"].items()),
           "",
           f"{'t=0 margin':<22}{'AUC':>8}{'false alarm@0':>15}{'detection@0':>13}"]
  for name, p in summary["predictors"].items():
    lines.append(f"{PREDICTOR_TITLES.get(name, name):<22}{_fmt(p['auc']):>8}{_fmt(p['false_alarm_at_0']):>15}"
                 f"{_fmt(p['detection_at_0']):>13}")
  lines += ["", f"{'lead time [s] (falls)':<22}{'median':>8}{'mean':>8}{'warned':>9}"]
  for name, p in summary["lead_time"].items():
    title = "height heuristic" if name == "height" else PREDICTOR_TITLES.get(name, name)
    warned = "-" if p["warned_share"] is None else f"{100 * p['warned_share']:.0f}%"
    lines.append(f"{title:<22}{_fmt(p['median']):>8}{_fmt(p['mean']):>8}{warned:>9}")
  tm = summary["timing"]
  lines += ["", f"time: {tm['total']:.1f} s total; first batch (compilation included): simulation "
            f"{tm['sim_first']:.1f} s, engine {tm['engine_first']:.1f} s, baselines {tm['baselines_first']:.1f} s",
            f"rates ({tm['rates_from']}): simulation {_fmt(tm['sim_env_steps_per_s'], ',.0f')} env-steps/s, "
            f"engine {_fmt(tm['engine_states_per_s'], ',.0f')} states/s, baselines "
            f"{_fmt(tm['baselines_states_per_s'], ',.0f')} states/s"]
  return "\n".join(lines)


# ---------------------------------------------------------------------------
# Plots and files
# ---------------------------------------------------------------------------
def plot_margins(arrays: Dict[str, np.ndarray], ax=None, n_each: int = 6, seed: int = 0, title=None):
  """capjax's margin over time of ``n_each`` random falls and non-falls (symlog axis; x: fall)."""
  import matplotlib.pyplot as plt
  if ax is None:
    _, ax = plt.subplots(figsize=(7, 4.5))
  rng = np.random.default_rng(seed)
  t, fell = arrays["time"], arrays["fell"]
  for sel, color, name in ((~fell, "tab:blue", "no fall"), (fell, "tab:red", "fall")):
    idx = np.flatnonzero(sel)
    idx = rng.choice(idx, size=min(n_each, idx.size), replace=False) if idx.size else idx
    for j, i in enumerate(idx):
      m = arrays["margin"][i]
      # after a fall the robot is not held any more (it sinks through the floor: only soles
      # and hands collide); that part is drawn faint
      k = min(np.searchsorted(t, arrays["fall_time"][i] - 1e-9), len(t) - 1) if fell[i] else len(t) - 1
      ax.plot(t[:k + 1], m[:k + 1], color=color, lw=1, alpha=0.85, label=name if j == 0 else None)
      if fell[i]:
        ax.plot(t[k:], m[k:], color=color, lw=0.6, alpha=0.2)
        ax.plot(t[k], m[k], "x", color="k", ms=6)
  ax.axhline(0.0, color="k", lw=0.8)
  ax.set_yscale("symlog", linthresh=0.1)
  ax.set_xlabel("time after the push [s]")
  ax.set_ylabel("capjax margin (>0: m/s^2 left, <0: m/s unkilled)")
  ax.set_title(title or "margin over time (x: fall; faint: after it)")
  ax.legend(loc="best", fontsize=8)
  return ax


def plot_lead_times(arrays: Dict[str, np.ndarray], ax=None, title=None):
  """Histograms of the lead times (> 0) of capjax, the height heuristic and the CP support margin over the falls."""
  import matplotlib.pyplot as plt
  if ax is None:
    _, ax = plt.subplots(figsize=(6, 4))
  leads = lead_times(arrays)
  top = max([float(np.max(x)) for x in leads.values() if x.size] + [0.05])
  bins = np.linspace(0.0, top, 31)
  # step outlines in different styles: the predictors often warn at the same record
  styles = (("capjax", "tab:green", "-", 2.5), ("height", "tab:gray", "-", 1.5),
            ("cp_support_polygon", "tab:orange", "--", 1.5))
  for name, color, ls, lw in styles:
    if name in leads and leads[name].size:
      x = leads[name]
      label = "height heuristic" if name == "height" else PREDICTOR_TITLES[name]
      label += f" (median {np.median(x):.2f} s; not warned: {int(np.sum(x <= 0))})"
      # the falls it did not warn of (lead 0) are counted in the legend, not drawn: their bar
      # would dwarf the rest
      warned = x[x > 0]
      if warned.size:
        ax.hist(warned, bins=bins, histtype="step", lw=lw, ls=ls, color=color, label=label)
      else:
        ax.plot([], [], lw=lw, ls=ls, color=color, label=label)
  ax.set_xlabel("lead time before the fall [s] (falls warned of)")
  ax.set_ylabel("falls [count]")
  ax.set_title(title or "lead time of the warning")
  ax.legend(loc="best", fontsize=8)
  return ax


def plot_roc_t0(arrays: Dict[str, np.ndarray], ax=None, title=None):
  """ROC curves of the t=0 margins against the outcome (like the paper's Fig. 4)."""
  margins = {PREDICTOR_TITLES[k]: v for k, v in t0_margins(arrays).items()}
  return metrics.plot_roc(margins, arrays["fell"], ax=ax, title=title or "ROC of the t=0 margin")


def readme_text(exp: Experiment, command: str = "") -> str:
  """``README.txt`` for ``labels.npz``: settings, then every key with dtype, shape and meaning."""
  out = ["labels.npz: push-recovery rollouts of the capjax humanoid, labelled by capjax and the capture-point "
         "baselines (after Del Prete, Tonneau & Mansard, T-RO 2018, Sec. V)", ""]
  if command:
    out += [f"Produced by: {command}", ""]
  out += ["Settings:", *(f"  {k}: {v}" for k, v in dataclasses.asdict(exp.settings).items()), "",
          "Load with numpy.load('labels.npz'); no pickle is needed. n = rollouts, T = records, K = contact slots.",
          "", "Keys:"]
  for key, value in exp.arrays.items():
    out.append(f"  {key}  {value.dtype}  {tuple(value.shape)}")
    out.append(f"      {ARRAY_DOCS.get(key, '(undocumented)')}")
  out += ["", "Status codes:", *(f"  {int(s):>2} {s.name}" for s in Status)]
  return "\n".join(out) + "\n"


def write_outputs(exp: Experiment, out_dir: Path, command: str = "", plots: bool = True) -> List[Path]:
  """Writes ``labels.npz``, ``README.txt``, ``summary.json``, ``summary.txt`` and the plots into ``out_dir``.

  Plots (PNG): ``margin_over_time.png``, ``roc_t0.png`` (needs falls and
  non-falls), ``lead_time_hist.png`` (needs falls). Returns the paths written.
  """
  out_dir = Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  paths = [out_dir / "labels.npz", out_dir / "README.txt", out_dir / "summary.json", out_dir / "summary.txt"]
  np.savez_compressed(paths[0], **exp.arrays)
  paths[1].write_text(readme_text(exp, command))
  paths[2].write_text(json.dumps({"command": command, **exp.summary}, indent=2) + "\n")
  paths[3].write_text(summary_text(exp.summary) + "\n")
  if plots:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    scene = exp.settings.scene
    fell = exp.arrays["fell"]
    jobs = [("margin_over_time.png", lambda ax: plot_margins(exp.arrays, ax, title=f"{scene}: margin over time"))]
    if 0 < fell.sum() < fell.size:
      jobs.append(("roc_t0.png", lambda ax: plot_roc_t0(exp.arrays, ax, title=f"{scene}: ROC of the t=0 margin")))
    if fell.any():
      jobs.append(("lead_time_hist.png", lambda ax: plot_lead_times(exp.arrays, ax, title=f"{scene}: lead time")))
    for name, draw in jobs:
      fig, ax = plt.subplots(figsize=(6.5, 4.5))
      draw(ax)
      fig.tight_layout()
      fig.savefig(out_dir / name, dpi=110)
      plt.close(fig)
      paths.append(out_dir / name)
  return paths


# ---------------------------------------------------------------------------
# Throughput
# ---------------------------------------------------------------------------
def make_step_only(model: mujoco.MjModel, n_steps: int, controller: Optional[rollout.Controller] = None):
  """A jitted ``f(qvel0 (n, nv)) -> (n,)`` that runs ``n_steps`` controlled ``mjx.step`` and records nothing.

  The baseline cost of the simulation itself, to compare the rollout's state
  extraction and the labelling with.
  """
  controller = rollout.pd_controller() if controller is None else controller
  mx = mjx.put_model(model)
  template = mjx.make_data(mx)
  target = jnp.asarray(model.key_qpos[0])

  def one(qvel0):
    def body(d, _):
      return mjx.step(mx, d.replace(ctrl=controller(mx, d, target))), None

    d, _ = jax.lax.scan(body, template.replace(qpos=target, qvel=qvel0), None, length=n_steps)
    return d.qpos[2]

  return jax.jit(jax.vmap(one))


def _best_of(fn, arg, repeats: int) -> Tuple[float, float]:
  """``(first call [s], best of ``repeats`` warm calls [s])``."""
  _, first = _timed(fn, arg)
  return first, min(_timed(fn, arg)[1] for _ in range(repeats))


def measure_throughput(scene: str = "flat", batch: int = 100, n_steps: int = 250, record_every: int = 5,
                       push_max: float = 1.0, seed: int = 0, repeats: int = 2, max_contacts: int = 12,
                       config: Config = Config()) -> Dict[str, Any]:
  """Times ``mjx.step``, the rollout and the labelling of its states at one batch size.

  All stages run on the same ``batch`` pushed rollouts of ``n_steps`` steps
  (recorded every ``record_every``): controlled ``mjx.step`` alone
  (:func:`make_step_only`), the rollout with its recording
  (:func:`capjax.mjx.rollout.make_rollout`), :func:`capjax.capturability` on the
  ``batch x T`` recorded states, and both capture-point margins on them. Each is
  the best of ``repeats`` warm calls (compilation apart).

  Returns:
    A JSON-serializable dict: seconds per call and first call of each stage;
    ``us_per_env_step`` of the plain steps and of the rollout; ``states_per_s``
    of the engine and the baselines; ``engine_state_vs_step``: one engine call
    per state over one ``mjx.step`` per environment (how many steps one labelled
    state costs); ``labelling_vs_simulation``: labelling time over step time
    when one state in ``record_every`` steps is labelled.
  """
  model = scenes.load_scene(scene)
  st = Settings(scene=scene, n_rollouts=batch, push_range=(0.0, push_max), seed=seed)
  v = jnp.asarray(push_velocities(model, st))
  step_only = make_step_only(model, n_steps)
  run = rollout.make_rollout(model, n_steps, record_every=record_every, max_contacts=max_contacts)
  step_first, step_s = _best_of(step_only, v, repeats)
  sim_first, sim_s = _best_of(run, v, repeats)
  traj = run(v)
  n_states = int(traj.slide.size)
  eng = lambda s: _engine(s, config)
  eng_first, eng_s = _best_of(eng, traj.state, repeats)
  base_first, base_s = _best_of(_baselines_all, traj.state, repeats)
  env_steps = batch * n_steps
  step_us = 1e6 * step_s / env_steps
  eng_us = 1e6 * eng_s / n_states
  return {
      "scene": scene, "batch": batch, "n_steps": n_steps, "record_every": record_every, "n_states": n_states,
      "dtype": str(traj.state.com.dtype), "backend": jax.default_backend(),
      "step_only_s": step_s, "step_only_first_s": step_first, "us_per_env_step": step_us,
      "rollout_s": sim_s, "rollout_first_s": sim_first, "rollout_us_per_env_step": 1e6 * sim_s / env_steps,
      "engine_s": eng_s, "engine_first_s": eng_first, "engine_states_per_s": n_states / eng_s,
      "engine_us_per_state": eng_us,
      "baselines_s": base_s, "baselines_first_s": base_first, "baselines_states_per_s": n_states / base_s,
      "engine_state_vs_step": eng_us / step_us,
      "labelling_vs_simulation": eng_s / step_s,
      "labelling_with_baselines_vs_simulation": (eng_s + base_s) / step_s,
  }
