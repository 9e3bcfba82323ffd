"""Tests of capjax.metrics (ROC curve, AUC, plot) against brute-force counts."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from capjax.metrics import ROC, auc, plot_roc, roc


def _mann_whitney(margin, fell):
  # All (fall, non-fall) pairs: 1 if the fall has the smaller margin, 0.5 on a tie.
  a = margin[fell][:, None]
  b = margin[~fell][None, :]
  return float(np.mean((a < b) + 0.5 * (a == b)))


def _random_data(seed, n=400, levels=15):
  rng = np.random.default_rng(seed)
  fell = rng.random(n) < 0.4
  # Few distinct (rounded) values: many ties within and across classes.
  margin = np.round(rng.normal(size=n) - 0.8 * fell, 1)
  margin = np.clip(margin, -levels / 10, levels / 10)
  return margin, fell


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_auc_equals_mann_whitney_with_ties(seed):
  margin, fell = _random_data(seed)
  assert len(np.unique(margin)) < len(margin) // 4        # ties really are there
  assert auc(margin, fell) == pytest.approx(_mann_whitney(margin, fell), abs=1e-12)
  assert auc(roc(margin, fell)) == pytest.approx(_mann_whitney(margin, fell), abs=1e-12)


def test_auc_with_infinite_margins():
  margin, fell = _random_data(7)
  margin = margin.copy()
  margin[:5] = np.inf
  margin[5:10] = -np.inf
  margin[10:15] = np.inf
  r = roc(margin, fell)
  assert (r.false_alarm[0], r.detection[0]) == (0.0, 0.0)
  assert (r.false_alarm[-1], r.detection[-1]) == (1.0, 1.0)
  assert auc(r) == pytest.approx(_mann_whitney(margin, fell), abs=1e-12)


def test_curve_shape_and_thresholds():
  margin, fell = _random_data(4)
  r = roc(margin, fell)
  assert isinstance(r, ROC)
  M = len(np.unique(margin)) + 2
  for a in (r.false_alarm, r.detection, r.thresholds):
    assert a.dtype == np.float64 and a.shape == (M,)
    assert np.all(np.diff(a) >= 0.0)
  assert (r.false_alarm[0], r.detection[0], r.thresholds[0]) == (0.0, 0.0, -np.inf)
  assert (r.false_alarm[-1], r.detection[-1], r.thresholds[-1]) == (1.0, 1.0, np.inf)
  # Each interior point is the rates of margin <= threshold, counted directly.
  for i in (1, M // 2, M - 2):
    pred = margin <= r.thresholds[i]
    assert r.detection[i] == pytest.approx(pred[fell].mean())
    assert r.false_alarm[i] == pytest.approx(pred[~fell].mean())
  assert (r.n_falls, r.n_non_falls) == (int(fell.sum()), int((~fell).sum()))


def test_perfect_and_reversed_separator():
  fell = np.array([True] * 5 + [False] * 7)
  margin = np.concatenate([-np.arange(1.0, 6.0), np.arange(0.5, 7.5)])
  assert auc(margin, fell) == 1.0
  assert auc(-margin, fell) == 0.0
  assert auc(np.zeros(12), fell) == 0.5           # all tied: chance
  r = roc(margin, fell)
  assert r.at_zero == (0.0, 1.0)


def test_at_zero_matches_direct_rates():
  margin, fell = _random_data(5)
  assert np.any(margin == 0.0)                     # the "<=" side of the threshold matters
  pred = margin <= 0.0
  r = roc(margin, fell)
  assert r.at_zero == (pytest.approx(pred[~fell].mean()), pytest.approx(pred[fell].mean()))
  # The threshold-0 point lies on the curve.
  i = int(np.searchsorted(r.thresholds[1:], 0.0, side="right"))
  assert (r.false_alarm[i], r.detection[i]) == pytest.approx(r.at_zero)


def test_jax_arrays_and_any_shape():
  margin, fell = _random_data(6, n=240)
  ref = roc(margin, fell)
  r = roc(jnp.asarray(margin.reshape(12, 20)), jnp.asarray(fell.reshape(12, 20)))
  np.testing.assert_array_equal(r.false_alarm, ref.false_alarm)
  np.testing.assert_array_equal(r.detection, ref.detection)
  # float32 JAX margins (the engine's float32 mode) are accepted too.
  assert auc(jnp.asarray(margin, dtype=jnp.float32), jnp.asarray(fell)) == pytest.approx(auc(ref))
  # 0/1 labels are accepted as booleans.
  assert auc(margin, fell.astype(int)) == auc(ref)


def test_errors():
  margin, fell = _random_data(8, n=50)
  bad = margin.copy()
  bad[3] = np.nan
  with pytest.raises(ValueError, match="NaN"):
    roc(bad, fell)
  with pytest.raises(ValueError, match="both falls and non-falls"):
    roc(margin, np.ones(50, bool))
  with pytest.raises(ValueError, match="both falls and non-falls"):
    auc(margin, np.zeros(50, bool))
  with pytest.raises(ValueError, match="same shape"):
    roc(margin, fell[:-1])
  with pytest.raises(ValueError, match="boolean"):
    roc(margin, np.full(50, 2))
  with pytest.raises(ValueError):
    auc(margin)


def test_plot_roc_agg():
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  margin, fell = _random_data(9)
  noisy = margin + np.random.default_rng(0).normal(size=margin.shape)
  margins = {"capturability": margin, "capture point": noisy}
  ax = plot_roc(margins, fell, title="2 contacts")
  try:
    assert len(ax.lines) == len(margins) + 1      # one curve per margin + the chance diagonal
    np.testing.assert_array_equal(ax.lines[-1].get_xdata(), [0.0, 1.0])
    assert ax.lines[-1].get_linestyle() == "--"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[0] == f"capturability (AUC {auc(margin, fell):.3f})"
    assert len(ax.collections) == len(margins)   # the threshold-0 stars
    np.testing.assert_allclose(ax.collections[0].get_offsets()[0], roc(margin, fell).at_zero)
    assert ax.get_title() == "2 contacts"
    # Drawing on a given axes returns it.
    fig, ax2 = plt.subplots()
    assert plot_roc({"m": margin}, fell, ax=ax2) is ax2
    plt.close(fig)
  finally:
    plt.close(ax.figure)
