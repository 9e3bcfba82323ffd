"""The summary of a push-recovery experiment: margins at the push, lead times, AUCs, rates, text table.

Functions of the dataset ``arrays`` (:data:`ARRAY_DOCS`'s keys, ``n``
rollouts, ``T`` records): :func:`t0_margins` (``predictor -> (n,)``),
:func:`push_states` (a :class:`capjax.CentroidalState` ``(n,)``),
:func:`lead_times` and :func:`height_lead_times` (``(n_falls,)`` [s]);
:func:`summarize` turns an :class:`Experiment` into a JSON-serializable dict
(fall rate, AUC and ROC points at 0 of each t=0 margin, lead times, statuses,
stage rates), :func:`summary_text` prints it as a table, and
:func:`add_speed_margin` adds :func:`capjax.speed_margin` at the push to an
experiment.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict, Optional

import jax.numpy as jnp
import numpy as np

import capjax
from capjax import baselines as cp_baselines
from capjax import metrics
from capjax.mjx import rollout
from capjax.mjx._experiment_data import PREDICTOR_TITLES, Experiment
from capjax.types import Config, Status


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
