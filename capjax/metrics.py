"""ROC curves and their AUC for fall-prediction margins (paper Section V, Fig. 4).

A margin (capjax's capturability margin, a capture-point distance, ...)
predicts a fall when ``margin <= threshold``.  Against ground-truth outcomes
``fell`` (True: the robot fell), sweeping the threshold gives the ROC curve:

* detection rate (true-positive rate): fraction of falls that are predicted;
* false-alarm rate (false-positive rate): fraction of non-falls predicted.

The paper's stars are the threshold-0 point (the label the margin's sign
gives: ``margin <= 0`` means "will fall").  Everything is NumPy float64 on
host; inputs may be NumPy or JAX arrays.  matplotlib is imported only by
:func:`plot_roc`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ROC", "roc", "auc", "plot_roc"]


@dataclass(frozen=True, eq=False)
class ROC:
  """A ROC curve, from (0, 0) to (1, 1).

  Attributes
  ----------
  false_alarm : (M,) float64
    False-alarm rate at each threshold, non-decreasing, first 0, last 1.
  detection : (M,) float64
    Detection rate at each threshold, non-decreasing, first 0, last 1.
  thresholds : (M,) float64
    A fall is predicted when ``margin <= thresholds[i]``, non-decreasing.
    ``thresholds[0] = -inf`` stands for "no fall predicted" (the (0, 0) end,
    even when some margins are -inf; those then repeat -inf at index 1); the
    others are the distinct margins, then +inf (all predicted) if the largest
    margin is finite.
  at_zero : (float, float)
    ``(false_alarm, detection)`` at threshold 0, i.e. of ``margin <= 0``.
  n_falls, n_non_falls : int
    Class sizes.
  """

  false_alarm: np.ndarray
  detection: np.ndarray
  thresholds: np.ndarray
  at_zero: tuple[float, float]
  n_falls: int
  n_non_falls: int


def _check(margin, fell):
  """Flattened (margin float64, fell bool) after validation."""
  m = np.asarray(margin, dtype=np.float64)
  f = np.asarray(fell)
  if m.shape != f.shape:
    raise ValueError(f"margin and fell must have the same shape, got {m.shape} and {f.shape}")
  m, f = m.reshape(-1), f.reshape(-1)
  if f.dtype != np.bool_:
    if f.size and not np.all((f == 0) | (f == 1)):
      raise ValueError("fell must be boolean (or 0/1)")
    f = f.astype(bool)
  if np.any(np.isnan(m)):
    raise ValueError(f"margin contains {int(np.isnan(m).sum())} NaN value(s); a ROC needs an order")
  n_f = int(f.sum())
  if n_f == 0 or n_f == f.size:
    raise ValueError(
      f"a ROC needs both falls and non-falls, got {n_f} falls out of {f.size} samples")
  return m, f


def roc(margin, fell) -> ROC:
  """ROC curve of ``margin`` as a fall predictor (fall predicted iff ``margin <= threshold``).

  Parameters
  ----------
  margin : array, any shape
    The margin of each sample (any unit; +-inf allowed, NaN not).
  fell : bool array, same shape
    Ground truth, True where the robot fell.

  Returns
  -------
  ROC

  Raises ValueError on a shape mismatch, NaN margins, or when one class is
  empty (the rates are then undefined).
  """
  m, f = _check(margin, fell)
  n_f = int(f.sum())
  n_s = f.size - n_f
  values, inverse = np.unique(m, return_inverse=True)     # sorted distinct margins
  inverse = inverse.reshape(-1)
  # Rates at threshold values[i] count the samples with margin <= values[i].
  tp = np.cumsum(np.bincount(inverse[f], minlength=values.size))
  fp = np.cumsum(np.bincount(inverse[~f], minlength=values.size))
  thresholds = np.concatenate([[-np.inf], values])
  detection = np.concatenate([[0.0], tp / n_f])
  false_alarm = np.concatenate([[0.0], fp / n_s])
  if np.isfinite(values[-1]):
    thresholds = np.append(thresholds, np.inf)
    detection = np.append(detection, 1.0)
    false_alarm = np.append(false_alarm, 1.0)
  pred0 = m <= 0.0
  at_zero = (float(np.sum(pred0 & ~f)) / n_s, float(np.sum(pred0 & f)) / n_f)
  return ROC(false_alarm=false_alarm, detection=detection, thresholds=thresholds,
             at_zero=at_zero, n_falls=n_f, n_non_falls=n_s)


def auc(margin_or_roc, fell=None) -> float:
  """Area under the ROC curve (trapezoid rule over all its points).

  Accepts an :class:`ROC`, or ``(margin, fell)`` as for :func:`roc`.  Tied
  margins make a diagonal step, so the area equals the Mann-Whitney
  probability ``P(m_fall < m_non_fall) + 0.5 P(m_fall = m_non_fall)`` for a
  random fall and a random non-fall (1: perfect, 0.5: chance).
  """
  if isinstance(margin_or_roc, ROC):
    if fell is not None:
      raise ValueError("pass either an ROC or (margin, fell), not both")
    r = margin_or_roc
  else:
    if fell is None:
      raise ValueError("auc(margin, fell) needs fell")
    r = roc(margin_or_roc, fell)
  x, y = r.false_alarm, r.detection
  return float(np.sum(np.diff(x) * 0.5 * (y[1:] + y[:-1])))


def plot_roc(margins, fell, ax=None, title=None):
  """Draws the ROC curves of several margins on one axes, like the paper's Fig. 4.

  Parameters
  ----------
  margins : dict[str, array]
    Name -> margin of every sample (same shape as ``fell``).
  fell : bool array
    Ground truth, shared by all margins.
  ax : matplotlib Axes or None
    Where to draw (default: a new figure).
  title : str or None

  Returns
  -------
  matplotlib Axes
    One line per margin (AUC in its legend entry) with a star at threshold 0,
    and the dashed chance diagonal (the last line).
  """
  import matplotlib.pyplot as plt  # optional dependency: only needed here

  if ax is None:
    _, ax = plt.subplots(figsize=(5, 5))
  for name, margin in margins.items():
    r = roc(margin, fell)
    (line,) = ax.plot(r.false_alarm, r.detection, label=f"{name} (AUC {auc(r):.3f})")
    # scatter, not plot: the star is not a curve (ax.lines stays one per margin).
    ax.scatter([r.at_zero[0]], [r.at_zero[1]], marker="*", s=120, color=line.get_color(),
               edgecolors="k", linewidths=0.5, zorder=3)
  ax.plot([0.0, 1.0], [0.0, 1.0], linestyle="--", color="0.5", linewidth=1.0, label="chance")
  ax.set_xlim(0.0, 1.0)
  ax.set_ylim(0.0, 1.0)
  ax.set_aspect("equal")
  ax.set_xlabel("false-alarm rate [fraction of non-falls]")
  ax.set_ylabel("detection rate [fraction of falls]")
  if title is not None:
    ax.set_title(title)
  ax.legend(loc="lower right")
  return ax


def speed_margin_scores(state, fell, gravity=(0.0, 0.0, -9.81), *, config=None, chunk: int = 1024) -> dict:
  """The speed margin (:func:`capjax.speed_margin`) of ``state`` as a predictor of ``fell``: AUC and rates at 0.

  Args:
    state: a :class:`capjax.CentroidalState` with batch ``(n,)``.
    fell: ``(n,)`` bool, the outcome (falls are the positives).
    gravity: ``(3,)`` [m/s^2].
    config: the engine's :class:`capjax.Config` (default ``Config()``).
    chunk: states per call (the last one padded), so that every ``n`` uses one compiled program.

  Returns:
    ``{"margin": (n,) [m/s], "auc", "false_alarm_at_0", "detection_at_0", "mean_evaluations"}``
    (the rates and AUC are ``None`` when ``fell`` has one class only).
  """
  import jax

  from capjax.batching import map_chunked
  from capjax.speed_margin import speed_margin
  from capjax.types import Config
  config = Config() if config is None else config
  leaves, tree = jax.tree_util.tree_flatten(state)

  def judge(**arrays):
    r = speed_margin(jax.tree_util.tree_unflatten(tree, [arrays[str(i)] for i in range(len(leaves))]),
                     gravity=gravity, config=config)
    return {"margin": r.margin, "n_evaluations": r.n_evaluations}

  res = map_chunked(judge, {str(i): np.asarray(x) for i, x in enumerate(leaves)}, chunk_size=chunk, pad_small=True)
  m = res["margin"]
  f = np.asarray(fell, bool)
  out = {"margin": m, "auc": None, "false_alarm_at_0": None, "detection_at_0": None,
         "mean_evaluations": float(res["n_evaluations"].mean())}
  if 0 < f.sum() < f.size:
    c = roc(m, f)
    out.update(auc=auc(c), false_alarm_at_0=c.at_zero[0], detection_at_0=c.at_zero[1])
  return out
