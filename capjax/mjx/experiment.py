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

The experiment's types are in :mod:`capjax.mjx._experiment_data`, its summary
in :mod:`capjax.mjx._experiment_summary`, its figures and files in
:mod:`capjax.mjx._experiment_files`; this module runs it (and times it) and
re-exports them.
"""

from __future__ import annotations

import importlib.util
import os
import time
from typing import Any, Dict, List, Optional, Tuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

import capjax
from capjax._progress import Progress
from capjax.mjx import rollout, scenes
from capjax.mjx._experiment_data import ARRAY_DOCS, PREDICTOR_TITLES, PREDICTORS, Experiment, Settings, Timing
from capjax.mjx._experiment_files import plot_lead_times, plot_margins, plot_roc_t0, readme_text, write_outputs
from capjax.mjx._experiment_summary import (add_speed_margin, height_lead_times, lead_times, push_states, summarize,
                                            summary_text, t0_margins)
from capjax.types import Config

__all__ = [
    "PREDICTORS",
    "PREDICTOR_TITLES",
    "ARRAY_DOCS",
    "Settings",
    "Timing",
    "Experiment",
    "pin_to_one_cpu",
    "push_velocities",
    "run_experiment",
    "t0_margins",
    "push_states",
    "add_speed_margin",
    "lead_times",
    "height_lead_times",
    "summarize",
    "summary_text",
    "plot_margins",
    "plot_lead_times",
    "plot_roc_t0",
    "readme_text",
    "write_outputs",
    "make_step_only",
    "measure_throughput",
]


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
