"""The paper's analysis of false predictions (Sec. V-D, Figs. 5-6) and of CoM paths (Sec. V-E, Fig. 7).

For one contact setting, the pushed initial states of
:mod:`capjax.balance.sampling` are labelled by capjax, then every state is run
with each controller of :data:`capjax.balance.controller.ANALYSIS_VARIANTS`
*alone* (not the best of several): the standard controller, five without
whole-body limits that the predictor neglects, and two with the predictor's
simplifications as constraints (zero angular momentum, straight CoM path).
Each controller's outcome is a ground truth of its own, and the ROC of the one
capjax margin against each shows which neglected constraint costs the most
accuracy.

For Fig. 7, the standard controller reruns a random choice of true negatives
(recovered, predicted capturable) and false positives (recovered, predicted
not capturable) while recording the CoM; each path is put in the predicted
frame of :func:`predicted_frame` (the predicted straight path runs from
``(0, 0, 0)`` to ``(1, 0, 0)``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Dict, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import capjax
from capjax import metrics
from capjax.balance import controller as ctl
from capjax.balance import experiment as ex
from capjax.balance import simulate as sim

#: The paper ran the analysis for 2 and 3 contacts (Sec. V-D).
SETTINGS = {"2_coplanar": "flat", "3_contacts": "wall_hand"}

#: Figure groups: Fig. 5 (limits removed) and Fig. 6 (centroidal constraints added); the standard one in both.
GROUPS = {"whole_body": ("standard", "no_torque_limits", "no_position_limits", "no_position_torque_limits",
                         "no_position_velocity_limits", "no_limits"),
          "centroidal": ("standard", "zero_angular_momentum", "straight_path")}

#: Rates at margin 0 that the paper reports (Sec. V-D): ``(setting, variant) -> (detection, false alarm)``.
PAPER_RATES = {
    ("3_contacts", "standard"): (0.74, 0.023), ("3_contacts", "no_torque_limits"): (0.77, 0.024),
    ("3_contacts", "no_position_limits"): (0.80, 0.04), ("3_contacts", "no_position_torque_limits"): (0.81, 0.04),
    ("2_coplanar", "standard"): (0.98, 0.19), ("2_coplanar", "zero_angular_momentum"): (0.92, 0.01),
    ("2_coplanar", "straight_path"): (0.92, 0.186),
}


def predicted_frame(com0, final_com, com_vel0):
  """``(origin (n, 3), R (n, 3, 3), scale (n,))`` of Fig. 7's frame, per state.

  ``x`` is the predicted direction of motion (the initial CoM velocity's), ``z``
  is orthogonal to ``x`` and to the world's ``y`` (pointing up), ``y = z x x``;
  ``scale`` is one over the predicted distance ``|final_com - com0|``, so a
  point ``p`` maps to ``scale R (p - origin)`` and the predicted end to ``(1, 0, 0)``.
  Where ``x`` is along world ``y``, ``z`` is world ``z``.
  """
  com0, final_com, v = (np.asarray(a, np.float64) for a in (com0, final_com, com_vel0))
  x = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)
  z = np.cross(x, [0.0, 1.0, 0.0])
  nz = np.linalg.norm(z, axis=-1, keepdims=True)
  z = np.where(nz > 1e-9, z / np.maximum(nz, 1e-12), [0.0, 0.0, 1.0])
  z = np.where(z[:, 2:3] < 0, -z, z)
  y = np.cross(z, x)
  R = np.stack([x, y, z], axis=1)
  dist = np.einsum("ni,ni->n", final_com - com0, x)
  return com0, R, 1.0 / np.maximum(dist, 1e-12)


def to_predicted_frame(paths, com0, final_com, com_vel0) -> np.ndarray:
  """``(n, T, 3)`` CoM paths in :func:`predicted_frame`."""
  origin, R, scale = predicted_frame(com0, final_com, com_vel0)
  return scale[:, None, None] * np.einsum("nij,ntj->nti", R, np.asarray(paths) - origin[:, None])


@dataclasses.dataclass
class AnalysisResult:
  """Everything measured for one setting (per-state arrays are ``(n,)`` in the states' order).

  Attributes:
    margin, status: capjax's margin and :class:`capjax.Status` of each state.
    outcome: variant name -> ``(n,)`` :class:`~capjax.balance.simulate.Outcome` of that controller alone.
    paths: ``"true_negative"`` / ``"false_positive"`` -> ``(k, T, 3)`` standard-controller CoM paths in
      the predicted frame; path_index: the same keys -> ``(k,)`` the states they come from.
    flywheel: rate bound [N m] -> ``(n,)`` capjax's margin with that flywheel
      (``Config.angular_momentum_rate_max``), the extension beyond the paper.
  """

  setting: str
  scene: str
  margin: np.ndarray
  status: np.ndarray
  outcome: Dict[str, np.ndarray]
  paths: Dict[str, np.ndarray]
  path_index: Dict[str, np.ndarray]
  seconds: Dict[str, float]
  device: str
  flywheel: Dict[float, np.ndarray] = dataclasses.field(default_factory=dict)

  def fell(self, variant: str) -> np.ndarray:
    """``(n,)`` bool: the controller ``variant`` did not recover the state."""
    return self.outcome[variant] != sim.Outcome.RECOVERED


def flywheel_margins(states, robot: ctl.Robot, rates: Sequence[float]) -> Dict[float, np.ndarray]:
  """capjax's margin of every state with each flywheel bound of ``rates`` [N m]: ``rate -> (n,)``."""
  contacts = capjax.make_contacts(jnp.asarray(states.points), jnp.asarray(states.normals), robot.mu)
  com = jnp.asarray(states.com)
  g = jnp.asarray(robot.gravity, com.dtype)
  return {float(r): np.asarray(capjax.capturability(
      com, jnp.asarray(states.com_vel), contacts, mass=robot.mass, gravity=g,
      config=capjax.Config(angular_momentum_rate_max=float(r))).margin) for r in rates}


def run_analysis(setting: str, states, sim_settings: sim.Settings = sim.Settings(),
                 variants: Sequence[ctl.Variant] = ctl.ANALYSIS_VARIANTS, n_paths: int = 100, seed: int = 0,
                 progress=None, slots: Optional[int] = None, flywheel_rates: Sequence[float] = (),
                 checkpoint=None, pause_after: Optional[float] = None) -> AnalysisResult:
  """Labels ``states`` (:class:`capjax.balance.sampling.InitialStates`), runs every variant, records Fig. 7's paths.

  The paths have a point every ``sim_settings.chunk`` control steps: the
  trials and the paths share one compiled program. ``checkpoint``,
  ``pause_after``: the variants' trials pause and resume
  (:mod:`capjax.balance.simulate`; raises :class:`~capjax.balance.simulate.Paused`);
  the paths' reruns (at most ``2 n_paths`` trials) run to their end once those are done.
  """
  from capjax.mjx.scenes import load_scene
  scene = ex.SETTINGS[setting]
  model = load_scene(scene)
  robot = ex.robot_for(model, scene)
  settings = sim_settings._replace(centroidal_rows=True)
  program = sim.make_program(model, robot, settings)
  t0 = time.perf_counter()
  contacts = capjax.make_contacts(jnp.asarray(states.points), jnp.asarray(states.normals), robot.mu)
  res = capjax.capturability(jnp.asarray(states.com), jnp.asarray(states.com_vel), contacts, mass=robot.mass,
                             gravity=jnp.asarray(robot.gravity, jnp.asarray(states.com).dtype))
  margin, status, final_com = np.asarray(res.margin), np.asarray(res.status), np.asarray(res.final_com)
  flywheel = flywheel_margins(states, robot, flywheel_rates)
  t1 = time.perf_counter()
  qpos, qvel = np.asarray(states.qpos), np.asarray(states.qvel)
  runs = sim.run_variants(model, robot, qpos, qvel, variants, settings, progress=progress, program=program,
                          slots=slots, checkpoint=checkpoint, pause_after=pause_after)
  outcome = {v.name: r.outcome for v, r in zip(variants, runs)}
  t2 = time.perf_counter()
  # Fig. 7: recovered by the standard controller; predicted capturable or not.
  # A predicted path of zero length (the CoM stops at once) has no frame.
  recovered = outcome[variants[0].name] == sim.Outcome.RECOVERED
  dist = np.linalg.norm(final_com - np.asarray(states.com), axis=-1)
  rng = np.random.default_rng(seed)
  paths, index = {}, {}
  for name, pick in (("true_negative", recovered & (margin > 0)), ("false_positive", recovered & (margin <= 0))):
    idx = np.nonzero(pick & (dist > 1e-6))[0]
    idx = np.sort(rng.choice(idx, size=min(n_paths, idx.size), replace=False)) if idx.size else idx
    index[name] = idx
    if idx.size:
      p, _ = sim.com_paths(model, robot, qpos[idx], qvel[idx], variants[0], settings, every=settings.chunk,
                           program=program)
      paths[name] = to_predicted_frame(p, np.asarray(states.com)[idx], final_com[idx],
                                       np.asarray(states.com_vel)[idx])
    else:
      paths[name] = np.zeros((0, 1, 3))
  t3 = time.perf_counter()
  return AnalysisResult(setting=setting, scene=scene, margin=margin, status=status, outcome=outcome, paths=paths,
                        path_index=index, seconds={"predict": t1 - t0, "controllers": t2 - t1, "paths": t3 - t2},
                        device=str(jax.devices()[0].device_kind), flywheel=flywheel)


def _rates(margin, fell) -> dict:
  """AUC and the rates at margin 0 of ``margin`` against ``fell``; empty where one class is missing (no ROC)."""
  if not fell.any() or fell.all():
    return {}
  c = metrics.roc(margin, fell)
  return {"auc": metrics.auc(c), "false_alarm_at_0": c.at_zero[0], "detection_at_0": c.at_zero[1]}


def summarize(r: AnalysisResult) -> dict:
  """Per variant: falls, AUC of capjax's margin against that ground truth, rates at margin 0 (JSON-ready)."""
  out = {"setting": r.setting, "scene": r.scene, "states": int(r.margin.shape[0]), "seconds": r.seconds,
         "device": r.device, "variants": {},
         "paths": {k: int(v.shape[0]) for k, v in r.paths.items()}}
  for name in r.outcome:
    fell = r.fell(name)
    v = {"falls": int(fell.sum()),
         "outcomes": {o.name: int(np.sum(r.outcome[name] == o)) for o in sim.Outcome if o != sim.Outcome.RUNNING}}
    v.update(_rates(r.margin, fell))
    paper = PAPER_RATES.get((r.setting, name))
    if paper:
      v["paper_detection_at_0"], v["paper_false_alarm_at_0"] = paper
    out["variants"][name] = v
  # The flywheel's margins against each controller's ground truth (beyond the paper).
  out["flywheel"] = {}
  for rate, m in sorted(r.flywheel.items()):
    per = {name: _rates(m, r.fell(name)) for name in r.outcome}
    out["flywheel"][f"{rate:g}"] = {name: v for name, v in per.items() if v}
  for name, p in r.paths.items():
    if p.shape[0]:
      end = p[:, -1]
      out[f"{name}_path_end"] = {"x_median": float(np.median(end[:, 0])), "x_min": float(end[:, 0].min()),
                                 "x_max": float(end[:, 0].max()),
                                 "off_line_median": float(np.median(np.abs(p[:, :, 1:]).max(axis=(1, 2))))}
  return out


def _figure(ncols: int, size):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  return plt.subplots(1, ncols, figsize=size)


def _save(fig, path: Path) -> Path:
  import matplotlib.pyplot as plt
  fig.tight_layout()
  path.parent.mkdir(parents=True, exist_ok=True)
  fig.savefig(path, dpi=110)
  plt.close(fig)
  return path


def plot_rocs(r: AnalysisResult, group: str, path: Path) -> Path:
  """Figs. 5 / 6: the ROC of capjax's margin against each variant of ``group`` (stars at margin 0)."""
  fig, ax = _figure(1, (5, 5))
  names = [n for n in GROUPS[group] if n in r.outcome and r.fell(n).any() and not r.fell(n).all()]
  for name in names:
    c = metrics.roc(r.margin, r.fell(name))
    line, = ax.plot(c.false_alarm, c.detection, label=f"{name} (AUC {metrics.auc(c):.3f})")
    ax.scatter([c.at_zero[0]], [c.at_zero[1]], marker="*", s=120, color=line.get_color(), zorder=3)
  if names:
    ax.legend(fontsize=7, loc="lower right")
  else:
    ax.text(0.5, 0.5, "no ROC (one class only)", ha="center", va="center")
  ax.plot([0, 1], [0, 1], color="0.8", linewidth=0.8)
  ax.set_xlabel("false alarm rate")
  ax.set_ylabel("detection rate")
  ax.set_title(f"{ex.TITLES[r.setting]}: capjax vs each controller ({r.margin.shape[0]} states)", fontsize=9)
  return _save(fig, path)


def plot_paths(r: AnalysisResult, path: Path) -> Path:
  """Fig. 7: the CoM paths of true negatives and false positives in the predicted frame, xy and xz views."""
  fig, axes = _figure(2, (10, 4.5))
  colors = {"true_negative": "tab:blue", "false_positive": "tab:red"}
  for ax, (j, label) in zip(axes, ((1, "y"), (2, "z"))):
    for name, p in r.paths.items():
      for k in range(p.shape[0]):
        ax.plot(p[k, :, 0], p[k, :, j], color=colors[name], alpha=0.35, linewidth=0.7,
                label=f"{name.replace('_', ' ')} ({p.shape[0]})" if k == 0 else None)
    ax.scatter([1.0], [0.0], marker="*", s=150, color="k", zorder=3, label="predicted stop")
    ax.scatter([0.0], [0.0], marker="o", s=20, color="k", zorder=3)
    ax.set_xlabel("x (along the initial CoM velocity, predicted distance = 1)")
    ax.set_ylabel(label)
    ax.set_title(f"x{label} plane")
    ax.axis("equal")
  axes[0].legend(fontsize=8)
  fig.suptitle(f"{ex.TITLES[r.setting]}: CoM paths of the standard controller (Fig. 7)", fontsize=10)
  return _save(fig, path)


def save_result(r: AnalysisResult, path: Path) -> Path:
  """The per-state arrays and paths as ``.npz``, the summary as ``.json`` beside it."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  np.savez_compressed(path, margin=r.margin, status=r.status, **{"outcome_" + k: v for k, v in r.outcome.items()},
                      **{"paths_" + k: v for k, v in r.paths.items()},
                      **{"index_" + k: v for k, v in r.path_index.items()},
                      **{f"flywheel_{k:g}": v for k, v in r.flywheel.items()})
  path.with_suffix(".json").write_text(json.dumps(summarize(r), indent=1))
  return path


def load_result(path: Path) -> AnalysisResult:
  """The :class:`AnalysisResult` that :func:`save_result` wrote (``.npz`` and its ``.json``)."""
  path = Path(path)
  with np.load(path) as z:
    a = {k: z[k] for k in z.files}
  s = json.loads(path.with_suffix(".json").read_text())
  pick = lambda prefix: {k[len(prefix):]: v for k, v in a.items() if k.startswith(prefix)}
  return AnalysisResult(setting=s["setting"], scene=s["scene"], margin=a["margin"], status=a["status"],
                        outcome=pick("outcome_"), paths=pick("paths_"), path_index=pick("index_"),
                        seconds=s["seconds"], device=s["device"],
                        flywheel={float(k): v for k, v in pick("flywheel_").items()})


def merge_results(parts: Sequence[AnalysisResult]) -> AnalysisResult:
  """One setting's parts, run separately on disjoint states (``paper_analysis.py --start``), as one result.

  Arrays are concatenated in the parts' order; path indices are shifted to
  the merged order; seconds add up; ``device`` lists the distinct devices.
  """
  if not parts:
    raise ValueError("no parts to merge")
  if len({p.setting for p in parts}) != 1:
    raise ValueError(f"parts of different settings: {sorted({p.setting for p in parts})}")
  if len({tuple(p.outcome) for p in parts}) != 1 or len({tuple(sorted(p.flywheel)) for p in parts}) != 1:
    raise ValueError("parts with different controllers or flywheel bounds")
  cat = lambda xs: np.concatenate(list(xs))
  offsets = np.cumsum([0] + [p.margin.shape[0] for p in parts[:-1]])
  paths, index = {}, {}
  for name in parts[0].paths:
    kept = [p for p in parts if p.paths[name].shape[0]]
    if len({p.paths[name].shape[1:] for p in kept}) > 1:
      raise ValueError("parts recorded paths of different lengths (another --max-time or --chunk)")
    paths[name] = cat(p.paths[name] for p in kept) if kept else parts[0].paths[name]
    index[name] = cat(p.path_index[name] + o for p, o in zip(parts, offsets)).astype(np.int64)
  return AnalysisResult(
      setting=parts[0].setting, scene=parts[0].scene, margin=cat(p.margin for p in parts),
      status=cat(p.status for p in parts), outcome={k: cat(p.outcome[k] for p in parts) for k in parts[0].outcome},
      paths=paths, path_index=index,
      seconds={k: float(sum(p.seconds[k] for p in parts)) for k in parts[0].seconds},
      device=", ".join(sorted({p.device for p in parts})),
      flywheel={k: cat(p.flywheel[k] for p in parts) for k in parts[0].flywheel})
