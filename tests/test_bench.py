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


def test_profile_latency_counts_the_thunks_a_loop_executes():
  # scripts/profile_latency.py reads the compiled program (loop bodies) and the runtime's trace (thunks
  # executed): 8 more trips of a loop execute 8 more times its body's calls.
  import jax
  import jax.numpy as jnp
  from conftest import load_script
  prof = load_script("profile_latency")

  def body(i, t):
    for j in range(4):
      t = t - 1e-3 * jnp.outer(t[:, jnp.argmin(t[j] + i)], t[j])
    return t

  x = jnp.ones((4, 9))
  loops = {trips: jax.jit(lambda t, trips=trips: jax.lax.fori_loop(0, trips, body, t)) for trips in (2, 10)}
  (_, per_body), = prof.loop_bodies(loops[10].lower(x).compile().as_text())[0]
  assert per_body >= 4
  extra = prof.thunks_per_call(loops[10], x, calls=5) - prof.thunks_per_call(loops[2], x, calls=5)
  assert 8 * (per_body - 2) <= extra <= 8 * (per_body + 2), (extra, per_body)


def test_gpu_bound_counts_one_tableau_read_and_write_per_iteration():
  # scripts/gpu_bound.py: two feet (8 points, 32 generators) give the engine's 8 x 41 tableau; in float32 an
  # iteration moves 2 x 8 x 41 x 4 bytes, so 30 of them on a 1 TB/s card with no flop limit bound a state of
  # 100 I/O bytes (float64) at 1e12 / (50 + 30 x 2,624) states/s; the I/O bound ignores iterations.
  from conftest import load_script
  gb = load_script("gpu_bound")
  (io, carry), (rows, cols, tableau, io_bytes) = gb.bounds(8, 30, 60, 40, 4, 1e12, float("inf"))
  assert (rows, cols, tableau, io_bytes) == (8, 41, 8 * 41 * 4, 50)
  assert io == pytest.approx(1e12 / 50)
  assert carry == pytest.approx(1e12 / (50 + 30 * 2 * 8 * 41 * 4))
  # Arithmetic: the rank-one update alone, 2 x 8 x 41 flops per iteration.
  (io, carry), _ = gb.bounds(8, 30, 60, 40, 4, float("inf"), 1e9)
  assert io == carry == pytest.approx(1e9 / (30 * 2 * 8 * 41))


def test_cpu_bound_pivots_the_engines_tableau_as_gauss_jordan():
  # scripts/cpu_bound.py: the bare loop must do the work of real pivots on the engine's tableau size (two feet:
  # 8 x 41), or its speed bounds nothing. Checked against NumPy pivots with the same choice rule.
  import jax.numpy as jnp
  from conftest import load_script
  cb = load_script("cpu_bound")
  assert cb.tableau_shape(8) == (8, 41)
  T = np.random.default_rng(0).normal(size=(4, 8, 41))
  out = np.asarray(cb.bare_loop(jnp.asarray(T), 3, chunk=2))
  for t, o in zip(T, out):
    for _ in range(3):
      j = np.argmax(np.abs(t[7, :38]))
      r = np.argmax(np.abs(t[:6, j]))
      t = t - np.outer(t[:, j] - np.eye(8)[r], t[r] / t[r, j])
      assert np.allclose(t[:, j], np.eye(8)[r])
    np.testing.assert_allclose(o, t, rtol=1e-9, atol=1e-9)


def test_explain_misses_picks_the_missed_falls_and_on_request_the_false_alarms():
  # scripts/explain_misses.py reruns the falls capjax called capturable (margin > 0), and with --false-alarms
  # the recoveries it called not capturable (margin <= 0; a zero margin is a "will fall" label).
  from conftest import load_script
  em = load_script("explain_misses")
  fell = np.array([True, True, False, False, True, False])
  margin = np.array([0.5, -0.1, 0.0, 0.2, 1e-9, -3.0])
  assert em.picked(fell, margin).tolist() == [0, 4]
  assert em.picked(fell, margin, false_alarms=True).tolist() == [0, 2, 4, 5]


def test_unsolved_check_counts_runs_of_consecutive_capped_steps():
  # scripts/balance_unsolved_check.py --residuals: steps 3, 4, 5 and 9, 10 are two runs, the longest of 3.
  from conftest import load_script
  uc = load_script("balance_unsolved_check")
  capped = [(3, 0.1), (4, 0.5), (5, 0.2), (9, 2.0), (10, 0.3)]
  assert uc.capped_summary(capped) == (5, 2, 3, pytest.approx(0.3), pytest.approx(2.0))
  n, runs, longest, median, largest = uc.capped_summary([])
  assert (n, runs, longest) == (0, 0, 0) and np.isnan(median) and np.isnan(largest)


def test_bench_lp_kernel_reports_where_the_kernel_differs():
  # scripts/bench_lp_kernel.py: its agreement line must say DIFFER for any difference in statuses, pivot counts
  # or bases, and give the tableaux' largest relative difference, or its "=" means nothing; a narrow kernel
  # result (simplex_kernel.solve's) is held to the narrow form of the loop's.
  import jax.numpy as jnp
  from conftest import load_script
  from capjax import simplex
  blk = load_script("bench_lp_kernel")
  layout = simplex.Layout(n_lam=32)
  T = jnp.ones((3, 8, 41))
  sol = simplex.Solution(lp=simplex.LP(T=T, basis=jnp.zeros((3, 6), jnp.int32), t_row=jnp.zeros(3, jnp.int32),
                                       has_t=jnp.ones(3, bool)),
                         status=jnp.zeros(3, jnp.int32), n_pivots=jnp.ones(3, jnp.int32))
  assert blk.compare(sol, sol, layout) == "status =, pivots =, basis =, max |dT|/(1+|T|) 0.0e+00"
  other = sol._replace(status=sol.status.at[1].set(2), n_pivots=sol.n_pivots + 1,
                       lp=sol.lp._replace(T=T.at[0, 0, 0].set(5.0), basis=sol.lp.basis.at[2, 0].set(3)))
  assert blk.compare(sol, other, layout) == "status DIFFER, pivots DIFFER, basis DIFFER, max |dT|/(1+|T|) 2.0e+00"
  narrow = sol._replace(lp=simplex.narrow(sol.lp, layout, 32))
  assert blk.compare(sol, narrow, layout) == "status =, pivots =, basis =, max |dT|/(1+|T|) 0.0e+00"
  off = narrow._replace(lp=narrow.lp._replace(rhs1=narrow.lp.rhs1.at[1, 2].set(3.0),
                                              basis=narrow.lp.basis.at[0, 1].set(7)))
  assert blk.compare(sol, off, layout) == "status =, pivots =, basis DIFFER, max |dT|/(1+|T|) 1.0e+00"


def test_pricing_rule_swaps_in_steepest_edge_and_finds_the_same_optima(lps):
  """scripts/pricing_rule.py: under its rule simplex.solve reaches Dantzig's optima; the swap is undone after."""
  import jax
  import jax.numpy as jnp

  import pricing_rule
  from capjax import Config, simplex

  W, a, b0 = (jnp.asarray(x) for x in lps)
  layout, tol = simplex.Layout(W.shape[-1]), Config().tol(jnp.float64)
  lp = jax.vmap(simplex.init, in_axes=(0, 0, 0, 0, None, None, None))(W, a, b0, jnp.zeros_like(b0), 0.0, 1.0, tol)
  sols = {}
  for rule in ("dantzig", "steepest"):
    with pricing_rule._pricing(rule):
      sols[rule] = jax.vmap(lambda l: simplex.solve(l, layout, tol, 120, 4))(lp)
  assert simplex.primal_choice is pricing_rule._DANTZIG
  d, s = sols["dantzig"], sols["steepest"]
  np.testing.assert_array_equal(d.status, s.status)
  ok = np.asarray(d.status) == simplex.OPTIMAL
  assert ok.sum() > 60 and not np.array_equal(d.n_pivots, s.n_pivots)  # another rule, other walks
  t = lambda sol: np.asarray(jax.vmap(lambda l: simplex.t_value(l, layout)[0])(sol.lp))
  np.testing.assert_allclose(t(s)[ok], t(d)[ok], rtol=1e-9, atol=1e-9)


def test_bench_sampler_digest_tells_pools_apart():
  # scripts/bench_sampler.py's digest is how two versions of the sampler are shown to draw the same states:
  # it must change with any one array entry, by one ulp, and not with copying.
  import dataclasses
  import jax
  import jax.numpy as jnp
  import capjax
  from conftest import load_script
  digest = load_script("bench_sampler").digest
  pts = np.arange(24.0).reshape(1, 8, 3)
  c = capjax.Contacts(points=jnp.asarray(pts), normals=jnp.ones((1, 8, 3)), mu=jnp.full((1, 8), 0.5),
                      mask=jnp.ones((1, 8), bool))
  st = capjax.CentroidalState(com=jnp.zeros((1, 3)), com_vel=jnp.ones((1, 3)), mass=jnp.ones(1), contacts=c)
  assert digest(st) == digest(jax.tree_util.tree_map(jnp.array, st))
  nudged = dataclasses.replace(c, points=jnp.asarray(pts).at[0, 5, 1].set(np.nextafter(pts[0, 5, 1], np.inf)))
  assert digest(dataclasses.replace(st, contacts=nudged)) != digest(st)
  assert digest(dataclasses.replace(st, com_vel=-st.com_vel)) != digest(st)
