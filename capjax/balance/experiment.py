"""The paper's experiment (Sec. V-B, V-C, Fig. 4): predicted falls against the balance controller.

For each contact setting, the initial states of :mod:`capjax.balance.sampling`
are labelled by three margins (capjax's, and the capture point's distance to
the convex hull and to the support polygon), then every state is handed to
the balance controller (:func:`capjax.balance.simulate.best_of_variants`),
whose outcome is the ground truth. The ROC curves, their AUCs and the rates at
margin 0 follow, with the spread of AUCs over independent sub-samples
(Appendix E).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path
from typing import Dict, List, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import capjax
from capjax import metrics
from capjax.balance import controller as ctl
from capjax.balance import simulate as sim

#: The paper's four settings (Fig. 4a-d) and the scene of each.
SETTINGS = {"2_coplanar": "flat", "2_non_coplanar": "tilted", "3_contacts": "wall_hand", "4_contacts": "two_hands"}
TITLES = {"2_coplanar": "2 coplanar contacts", "2_non_coplanar": "2 non-coplanar contacts",
          "3_contacts": "3 contacts", "4_contacts": "4 contacts"}
PREDICTORS = ("capjax", "cp_convex_hull", "cp_support_polygon")
PREDICTOR_TITLES = {"capjax": "capjax", "cp_convex_hull": "CP convex hull", "cp_support_polygon": "CP support polygon",
                    "speed_margin": "speed margin"}
#: Predictors reported where a result holds them (``scripts/speed_margin_value.py`` adds them to saved results).
OPTIONAL_PREDICTORS = ("speed_margin",)


def predictors_of(r) -> tuple:
  """The predictors a :class:`SettingResult` holds margins of, in table order."""
  return PREDICTORS + tuple(k for k in OPTIONAL_PREDICTORS if k in r.margins)


def robot_for(model: mujoco.MjModel, scene: str) -> ctl.Robot:
  """The controller's :class:`~capjax.balance.controller.Robot` for a scene's contacts."""
  from capjax.balance.sampling import contact_model
  cm = contact_model(model, scene)
  return ctl.make_robot(model, cm.body, cm.local, cm.normal, cm.mu)


# A module-level jit: a second call with the same shapes (a resumed run, a notebook) compiles nothing.
_cp_margin = jax.jit(lambda c, v, k, g, region: capjax.capture_point_margin(c, v, k, region=region, gravity=g),
                     static_argnames=("region",))


def predict(com, com_vel, points, normals, mu: float, mass: float, gravity, batch: int = 4096) -> Dict[str, np.ndarray]:
  """The three margins of every state: ``(n,)`` arrays keyed by :data:`PREDICTORS`.

  Args:
    com, com_vel: ``(n, 3)``; points, normals: ``(n, K, 3)``; mu, mass: scalars.
  """
  contacts = capjax.make_contacts(jnp.asarray(points), jnp.asarray(normals), mu)
  com, com_vel = jnp.asarray(com), jnp.asarray(com_vel)
  g = jnp.asarray(gravity, com.dtype)
  res = capjax.capturability(com, com_vel, contacts, mass=mass, gravity=g)
  out = {"capjax": np.asarray(res.margin), "capjax_status": np.asarray(res.status)}
  for region in ("convex_hull", "support_polygon"):
    out["cp_" + region] = np.concatenate([np.asarray(_cp_margin(com[i:i + batch], com_vel[i:i + batch],
                                                                jax.tree_util.tree_map(lambda x: x[i:i + batch],
                                                                                       contacts), g, region))
                                          for i in range(0, com.shape[0], batch)])
  return out


@dataclasses.dataclass
class SettingResult:
  """Everything measured for one setting (arrays are ``(n,)``, in the states' order)."""

  setting: str
  scene: str
  margins: Dict[str, np.ndarray]
  fell: np.ndarray
  outcome: np.ndarray
  solved_by: np.ndarray
  variant_runs: List[dict]
  seconds_predict: float
  seconds_controller: float
  device: str


@functools.lru_cache(maxsize=8)
def _program(scene: str, settings: sim.Settings) -> sim.Program:
  # The trial program of a scene, built once per process: its compilations (minutes on a CPU) serve
  # every later run_setting of that scene and settings, a resumed one included.
  from capjax.mjx.scenes import load_scene
  model = load_scene(scene)
  return sim.make_program(model, robot_for(model, scene), settings)


def run_setting(setting: str, states, sim_settings: sim.Settings = sim.Settings(),
                variants: Sequence[ctl.Variant] = ctl.VARIANTS, progress=None, slots=None, checkpoint=None,
                pause_after=None) -> SettingResult:
  """Labels ``states`` (a :class:`capjax.balance.sampling.InitialStates`) and runs the controller on them.

  ``checkpoint``, ``pause_after``: the trials pause and resume
  (:mod:`capjax.balance.simulate`; raises :class:`~capjax.balance.simulate.Paused`).
  """
  from capjax.mjx.scenes import load_scene
  scene = SETTINGS[setting]
  model = load_scene(scene)
  robot = robot_for(model, scene)
  t0 = time.perf_counter()
  margins = predict(states.com, states.com_vel, states.points, states.normals, robot.mu, robot.mass, robot.gravity)
  t1 = time.perf_counter()
  gt = sim.best_of_variants(model, robot, np.asarray(states.qpos), np.asarray(states.qvel), variants, sim_settings,
                            progress=progress, slots=slots, checkpoint=checkpoint, pause_after=pause_after,
                            program=_program(scene, sim_settings))
  t2 = time.perf_counter()
  runs = []
  for idx, r in gt.per_variant:
    runs.append({"variant": r.variant, "trials": int(idx.size), "seconds": r.seconds,
                 "outcomes": {o.name: int(np.sum(r.outcome == o)) for o in sim.Outcome if o != sim.Outcome.RUNNING},
                 "qp_unsolved_steps": int(r.unsolved.sum()), "steps": int(r.steps.sum()),
                 "mean_qp_iterations": float(r.qp_iterations.sum() / max(r.steps.sum(), 1)),
                 "max_drift": float(r.max_drift.max()) if r.max_drift.size else 0.0})
  return SettingResult(setting=setting, scene=scene, margins=margins, fell=gt.fell, outcome=gt.outcome,
                       solved_by=gt.solved_by, variant_runs=runs, seconds_predict=t1 - t0, seconds_controller=t2 - t1,
                       device=str(jax.devices()[0].device_kind))


def subsamples(fell, n_sub: int, seed: int = 0) -> List[np.ndarray]:
  """Indices of up to ``n_sub`` disjoint random sub-samples of ``len(fell) // n_sub`` states, each with both classes."""
  n = fell.shape[0]
  size = max(n // n_sub, 1)
  perm = np.random.default_rng(seed).permutation(n)
  out = []
  for i in range(n_sub):
    idx = perm[i * size:(i + 1) * size]
    if idx.size < size or fell[idx].all() or not fell[idx].any():
      break
    out.append(idx)
  return out


def subsample_aucs(margin, fell, n_sub: int, seed: int = 0) -> np.ndarray:
  """AUCs on the :func:`subsamples` (Appendix E's spread)."""
  return np.asarray([metrics.auc(margin[idx], fell[idx]) for idx in subsamples(fell, n_sub, seed)])


def summarize(r: SettingResult, n_sub: int = 10) -> dict:
  """AUCs, rates at margin 0 and the sub-sample spread of one setting (JSON-ready)."""
  n = r.fell.shape[0]
  s = {"setting": r.setting, "scene": r.scene, "states": int(n), "falls": int(r.fell.sum()),
       "outcomes": {o.name: int(np.sum(r.outcome == o)) for o in sim.Outcome if o != sim.Outcome.RUNNING},
       "recovered_by_variant": {v["variant"]: int(np.sum(r.solved_by == i)) for i, v in enumerate(r.variant_runs)},
       "variant_runs": r.variant_runs, "seconds_predict": r.seconds_predict,
       "seconds_controller": r.seconds_controller, "device": r.device, "predictors": {}}
  if r.fell.all() or not r.fell.any():
    return s
  size = max(n // n_sub, 1)
  for name in predictors_of(r):
    m = r.margins[name]
    c = metrics.roc(m, r.fell)
    sub = subsample_aucs(m, r.fell, n_sub)
    s["predictors"][name] = {"auc": metrics.auc(c), "false_alarm_at_0": c.at_zero[0], "detection_at_0": c.at_zero[1],
                             "auc_subsamples": sub.tolist(), "subsample_size": size}
  return s


def plot_setting(r: SettingResult, path: Path, n_sub: int = 10) -> Path:
  """One PNG like the paper's Fig. 4: the three ROC curves, stars at margin 0, sub-sample curves faint."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots(figsize=(5, 5))
  if r.fell.all() or not r.fell.any():
    # One class only (tiny runs): no ROC exists; say so in the figure.
    ax.text(0.5, 0.5, f"{TITLES[r.setting]}: {int(r.fell.sum())} falls of {r.fell.shape[0]}\nno ROC (one class)",
            ha="center", va="center")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
  names = predictors_of(r)
  metrics.plot_roc({PREDICTOR_TITLES[k]: r.margins[k] for k in names}, r.fell, ax=ax,
                   title=f"{TITLES[r.setting]} ({r.fell.shape[0]} states, {int(r.fell.sum())} falls)")
  colors = [line.get_color() for line in ax.lines[:len(names)]]
  for idx in subsamples(r.fell, n_sub):
    for k, color in zip(names, colors):
      c = metrics.roc(r.margins[k][idx], r.fell[idx])
      ax.plot(c.false_alarm, c.detection, color=color, alpha=0.15, linewidth=0.7)
  fig.tight_layout()
  path.parent.mkdir(parents=True, exist_ok=True)
  fig.savefig(path, dpi=110)
  plt.close(fig)
  return path


def save_result(r: SettingResult, path: Path) -> Path:
  """The per-state arrays of a setting as ``.npz`` (margins, fell, outcome, solved_by), its summary as ``.json``.

  :func:`load_result` reads both back.
  """
  path.parent.mkdir(parents=True, exist_ok=True)
  np.savez_compressed(path, fell=r.fell, outcome=r.outcome, solved_by=r.solved_by,
                      **{"margin_" + k: v for k, v in r.margins.items()})
  (path.with_suffix(".json")).write_text(json.dumps(summarize(r), indent=1))
  return path


def load_result(path: Path) -> SettingResult:
  """The :class:`SettingResult` that :func:`save_result` wrote to ``path`` (``.npz`` and its ``.json``)."""
  path = Path(path)
  with np.load(path) as z:
    arrays = {k: z[k] for k in z.files}
  s = json.loads(path.with_suffix(".json").read_text())
  margins = {k[len("margin_"):]: v for k, v in arrays.items() if k.startswith("margin_")}
  return SettingResult(setting=s["setting"], scene=s["scene"], margins=margins, fell=arrays["fell"],
                       outcome=arrays["outcome"], solved_by=arrays["solved_by"], variant_runs=s["variant_runs"],
                       seconds_predict=s["seconds_predict"], seconds_controller=s["seconds_controller"],
                       device=s["device"])


def merge_results(parts: Sequence[SettingResult]) -> SettingResult:
  """One setting's parts, run separately on disjoint states, as one result (arrays in the parts' order).

  A run of 10,000 trials does not fit one device call, so it is run in parts
  (``scripts/paper_experiment.py --start``) and merged: per-variant counts and
  seconds add up; ``device`` lists the distinct devices.
  """
  if not parts:
    raise ValueError("no parts to merge")
  if len({p.setting for p in parts}) != 1:
    raise ValueError(f"parts of different settings: {sorted({p.setting for p in parts})}")
  cat = lambda xs: np.concatenate(list(xs))
  runs: Dict[str, dict] = {}
  for p in parts:
    for v in p.variant_runs:
      acc = runs.setdefault(v["variant"], {"variant": v["variant"], "trials": 0, "seconds": 0.0, "outcomes": {},
                                           "qp_unsolved_steps": 0, "steps": 0, "qp_iterations": 0.0, "max_drift": 0.0})
      acc["trials"] += v["trials"]
      acc["seconds"] += v["seconds"]
      acc["qp_unsolved_steps"] += v["qp_unsolved_steps"]
      acc["steps"] += v["steps"]
      acc["qp_iterations"] += v["mean_qp_iterations"] * v["steps"]
      acc["max_drift"] = max(acc["max_drift"], v["max_drift"])
      for k, c in v["outcomes"].items():
        acc["outcomes"][k] = acc["outcomes"].get(k, 0) + c
  for acc in runs.values():
    acc["mean_qp_iterations"] = acc.pop("qp_iterations") / max(acc["steps"], 1)
  order = [v["variant"] for v in max(parts, key=lambda p: len(p.variant_runs)).variant_runs]
  return SettingResult(setting=parts[0].setting, scene=parts[0].scene,
                       margins={k: cat(p.margins[k] for p in parts) for k in parts[0].margins},
                       fell=cat(p.fell for p in parts), outcome=cat(p.outcome for p in parts),
                       solved_by=cat(p.solved_by for p in parts), variant_runs=[runs[k] for k in order],
                       seconds_predict=sum(p.seconds_predict for p in parts),
                       seconds_controller=sum(p.seconds_controller for p in parts),
                       device=", ".join(sorted({p.device for p in parts})))
