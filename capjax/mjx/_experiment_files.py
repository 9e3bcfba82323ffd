"""The figures and files of a push-recovery experiment (matplotlib imported only when drawing).

:func:`plot_margins` (margin over time of sample rollouts),
:func:`plot_lead_times` (lead-time histograms) and :func:`plot_roc_t0` (ROC of
the t=0 margins) draw into a matplotlib ``Axes`` and return it;
:func:`readme_text` documents ``labels.npz``; :func:`write_outputs` writes the
dataset, its README, the summary (JSON and text) and the PNG plots into a
folder and returns the paths written.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Dict, List

import numpy as np

from capjax import metrics
from capjax.mjx._experiment_data import ARRAY_DOCS, PREDICTOR_TITLES, Experiment
from capjax.mjx._experiment_summary import lead_times, summary_text, t0_margins
from capjax.types import Status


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
