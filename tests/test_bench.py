"""scripts/bench.py: the LP it times is the LP HiGHS solves, its options split as documented, its plot is drawn.

The timings themselves are not tested (they are measurements, reported by the script); what is tested is that the
LP section compares like with like, so that its "agree" column and its speed-ups mean something.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
sys.path.insert(0, str(SCRIPTS))

import bench  # noqa: E402


@pytest.fixture(scope="module")
def lps():
  return bench.lp_data(120, seed=3)


def test_the_tableau_and_highs_solve_the_same_lp(lps):
  W, a, b0 = lps
  assert W.shape == (120, 6, 32) and a.shape == b0.shape == (120, 6)
  cj = bench.time_capjax_lp(W, a, b0, "float64", min_time=0.01)
  highs = bench.time_highs(W, a, b0, 120)
  # Random stances in static equilibrium: LP (25) at alpha = 0 is feasible; bounded below for most.
  assert np.all(cj["status"] != 1) and np.all(highs["status"] != 2)
  assert np.array_equal(cj["status"] == 0, highs["status"] == 0)
  both = (cj["status"] == 0) & (highs["status"] == 0)
  assert both.sum() > 60
  np.testing.assert_allclose(cj["t"][both], highs["t"][both], rtol=1e-7, atol=1e-7)
  assert cj["per_lp_s"] > 0 and highs["per_lp_s"] > 0


def test_lp_section_reports_full_agreement_in_float64(lps):
  text = bench.lp_section(80, 20, 3, 0.01, ["float64"])
  row = next(line for line in text.splitlines() if line.startswith("| capjax tableau") and "float64" in line)
  assert row.rstrip(" |").endswith("100.00%"), row
  assert "| qpax" in text  # a row whether qpax is installed or not


def test_options_split_between_bench_and_bench_core():
  args, core = bench.parse_args(["--quick", "--sizes", "1", "10", "--contacts", "2c", "--mjx-batches"])
  assert args.mjx_batches == [] and args.lp_states == bench.LP_QUICK[0]
  assert core == ["--sizes", "1", "10", "--contacts", "2c", "--quick"]
  with pytest.raises(SystemExit):
    bench.parse_args(["--lp-states", "10", "--highs-lps", "20"])


def test_plot_draws_one_line_per_setting_and_dtype(tmp_path):
  rows = [dict(fn="capturability", setting=s, dtype=d, size=n, rate=1e3 * n ** 0.5)
          for s in ("2c", "4") for d in ("float64", "float32") for n in (1, 100, 10_000)]
  rows.append(dict(fn="cp_convex_hull", setting="2c", dtype="float64", size=1, rate=1.0))
  path = tmp_path / "fig" / "t.png"
  assert bench.plot(rows, path)
  assert path.stat().st_size > 10_000


def test_explain_misses_picks_the_missed_falls_and_on_request_the_false_alarms():
  # scripts/explain_misses.py reruns the falls capjax called capturable (margin > 0), and with --false-alarms
  # the recoveries it called not capturable (margin <= 0; a zero margin is a "will fall" label).
  from conftest import load_script
  em = load_script("explain_misses")
  fell = np.array([True, True, False, False, True, False])
  margin = np.array([0.5, -0.1, 0.0, 0.2, 1e-9, -3.0])
  assert em.picked(fell, margin).tolist() == [0, 4]
  assert em.picked(fell, margin, false_alarms=True).tolist() == [0, 2, 4, 5]
