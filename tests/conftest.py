"""Shared fixtures: float64 by default, the outside test data, oracle runs."""

import os
from pathlib import Path

# The suite runs what users get: XLA's default flags (no optimizer level of its own, no small-loop option: a test
# that wants the option runs it in a fresh process, tests/test_cpu_flags.py). capjax.cli.main() sets the option
# and the CPU device count in os.environ, as a program of its own does: _restore_environment puts the environment
# back after each test, so a test that ran it leaves nothing to the next one (or its subprocesses).

import jax  # noqa: E402

# Tests compare against a float64 oracle; float32 runs cast their inputs.
jax.config.update("jax_enable_x64", True)
# The CLI's persistent compilation cache stays off in tests (and their subprocesses), whatever the
# caller's environment says, unless a test names one (see the README on the cache and XLA:CPU aborts).
os.environ["CAPJAX_COMPILE_CACHE"] = "none"

import numpy as np  # noqa: E402
import pytest  # noqa: E402

#: The outside test data (tests/data/README.md: 400 states labelled by an independent method).
TESTDATA = Path(__file__).resolve().parent / "data" / "capturability_cases.npz"
SETTINGS = {"s2c": (2, True), "s2": (2, False), "s3": (3, False), "s4": (4, False)}

#: States per setting in the engine-vs-oracle comparison (the acceptance bar is 2000).
N_RANDOM = int(os.environ.get("CAPJAX_TEST_N", "2000"))


@pytest.fixture(scope="session")
def testdata():
  if not TESTDATA.exists():
    pytest.skip(f"outside test data not found at {TESTDATA}")
  return dict(np.load(TESTDATA))


# The costliest test files first (by test time per file in CI's tier, shipped configuration, 2-core AMD EPYC,
# docs/benchmarks.md#the-test-suite): CI runs them with ``-n 2 --dist loadfile``, one file
# per worker at a time, so a heavy file drawn last would leave the other worker
# idle for its length. The rest keep pytest's order. pytest-xdist would by
# default hand out the files with the most tests first (the 201 cheap ones of
# test_simplex.py, and test_gradients.py's 11 among the last): pytest_configure
# turns that off.
HEAVY_FIRST = ("test_capturability.py", "test_speed_margin.py", "test_gradients.py", "test_baselines.py", "test_api.py",
               "test_cpu_flags.py", "test_mjx.py", "test_balance.py", "test_simplex.py", "test_studies.py",
               "test_degenerate.py", "test_stress.py", "test_notebooks.py", "test_rl.py", "test_cli.py")


def pytest_configure(config):
  if hasattr(config.option, "loadscopereorder"):  # pytest-xdist >= 3.6
    config.option.loadscopereorder = False


#: Tests left out of CI's run (README: ``-m "not extended"``; ``pytest -m extended`` runs them). CI keeps every
#: module's contract in the shipped configuration: the engine against the oracle and the outside data in every
#: setting and both dtypes, derivatives against finite differences, bad input, the baselines, the MJX bridge,
#: the RL terms, the command line and the quickstart notebook. Left out are the same checks again in more
#: settings, sizes or dtypes, the Pallas kernels' equality runs beyond one per dtype (interpreted on the CPU),
#: and the end-to-end pipelines whose parts CI tests one by one. A key names a whole file or one test; its value
#: says what covers that ground in CI.
EXTENDED = {
    # end-to-end pipelines (the trial loop, the QP, the margins and the summaries: test_balance, test_metrics)
    "test_paper_analysis.py": "the analysis variants' trials (test_balance's variant QPs)",
    "test_paper_experiment.py": "the experiment end to end (test_balance's trials, test_metrics)",
    "test_notebooks.py::test_notebook_runs[02_geometry]": "test_plot",
    "test_notebooks.py::test_notebook_runs[03_mjx_labelling]": "test_mjx's rollout labelling",
    "test_notebooks.py::test_notebook_runs[04_gradients]": "test_gradients, test_studies",
    "test_cli.py::test_label_humanoid_tiny": "test_cli's direct-call equality, test_mjx's rollout labelling",
    "test_cli.py::test_compile_cache_is_written_and_reused": "test_cli's other jobs",
    "test_cli.py::test_label_matches_direct_call[float32]": "[float64]; float32 against the oracle: test_capturability",
    "test_rl.py::test_tiny_training_end_to_end": "the wrapper under jit and vmap, the reward's gradient",
    "test_rl.py::test_push_recovery_reset_matches_mujoco": "test_mjx's pushes",
    "test_mjx.py::test_every_scene_short_rollout_labelled": "the keyframe and rest-state tests",
    "test_mjx.py::test_scene_keyframes_touch": "the rest states of every scene",
    "test_sharding.py::test_sharded_equals_one_device": "one device equals capturability",
    "test_sharding.py::test_rollout_sharded_equals_one_device": "one device equals capturability",
    "test_balance.py::test_small_push_recovers_and_a_weak_robot_falls": "the controller's QP against Clarabel",
    "test_balance.py::test_a_paused_run_resumes_to_the_uninterrupted_result": "the QP, the dynamics terms",
    "test_balance.py::test_switched_off_limits_make_a_weak_robot_feasible": "the QP against Clarabel",
    "test_balance.py::test_straight_path_and_zero_angular_momentum_trials_keep_their_constraint": "the variant QPs",
    "test_balance.py::test_a_qp_left_unsolved_step_after_step_ends_the_trial": "test_qp's iteration cap",
    "test_balance.py::test_queued_trials_match_one_batch": "the QP, the dynamics terms",
    "test_qp.py::test_warm_start_converges_faster_and_to_the_same_point": "the plain solves against Clarabel",
    "test_qp.py::test_a_control_loops_plan_matches_the_plain_warm_started_solve": "the plain solves against Clarabel",
    "test_qp.py::test_batch_solve_gathers_hard_lanes_and_matches_the_plain_solve": "the plain solves",
    # the engine's checks again in more settings (the 2-contact settings stay)
    "test_gradients.py::test_directional_derivatives_match_central_differences[s3]": "[s2c], [s2]",
    "test_gradients.py::test_directional_derivatives_match_central_differences[s4]": "[s2c], [s2]",
    "test_gradients.py::test_c32_derivatives_match_central_differences[s2c]": "[s2]",
    "test_gradients.py::test_c32_derivatives_match_central_differences[s3]": "[s2]",
    "test_gradients.py::test_c32_derivatives_match_central_differences[s4]": "[s2]",
    "test_gradients.py::test_c33_restart_derivatives_match_central_differences": "the C3.3 closed form",
    "test_api.py::test_grad_of_margin_matches_finite_differences[s3]": "[s2c]",
    "test_properties.py::test_permutation_and_masked_or_duplicate_contacts": "test_degenerate, test_api",
    "test_properties.py::test_mass_scaling": "test_api's mass",
    "test_degenerate.py::test_verdict_does_not_depend_on_the_batch_size": "test_api's one compilation per shape",
    "test_capturability.py::test_flywheel_agrees_with_reference[s2-60.0]": "[s2c-10.0]",
    "test_capturability.py::test_flywheel_agrees_with_reference[s3-10.0]": "[s2c-10.0]",
    "test_capturability.py::test_flywheel_agrees_with_reference[s4-60.0]": "[s2c-10.0]",
    "test_capturability.py::test_flywheel_gradients_are_finite_and_it_needs_the_mass": "test_gradients",
    "test_capturability.py::test_walk_start_loop_changes_no_result[120]": "[12]",
    "test_baselines.py::test_support_polygon_membership_matches_robustness_lp[s2c]": "none: [s2] and distances",
    "test_baselines.py::test_support_polygon_membership_matches_robustness_lp[s3]": "the distances [s2]",
    "test_baselines.py::test_support_polygon_membership_matches_robustness_lp[s4]": "the distances [s2]",
    "test_baselines.py::test_support_polygon_distances_match_reference_polygon[s2c]": "[s2]",
    "test_baselines.py::test_support_polygon_distances_match_reference_polygon[s3]": "[s2]",
    "test_baselines.py::test_support_polygon_distances_match_reference_polygon[s4]": "[s2]",
    "test_baselines.py::test_degenerate_stances_are_finite_and_documented[float32]": "[float64]",
    "test_baselines.py::test_convex_hull_margin_matches_scipy_on_10000_stances": "the coplanar hull, the CP",
    "test_degenerate.py::test_degenerate_matches_oracle[single_point-float32]": "float64",
    "test_degenerate.py::test_degenerate_matches_oracle[collinear_points-float32]": "float64",
    "test_degenerate.py::test_degenerate_matches_oracle[handle_force_closure-float32]": "float64",
    "test_degenerate.py::test_degenerate_matches_oracle[walls_only-float32]": "float64",
    "test_degenerate.py::test_degenerate_matches_oracle[duplicated_contacts-float32]": "float64",
    "test_degenerate.py::test_degenerate_matches_oracle[single_point_above-float32]": "float64",
    "test_speed_margin.py::test_float32_agrees_in_sign_with_float32_labels": "float64's sign on every setting",
    "test_studies.py::test_worst_push_against_sampled_directions": "max_push's bracket",
    "test_studies.py::test_optimize_contact_improves_and_matches_grid": "max_push's bracket, the gradients",
    # sizes: the chunking and the compaction at CI's sizes stay
    "test_stress.py::test_gradient_over_several_chunks_runs": "test_gradients",
    "test_stress.py::test_garbage_at_batch_1e5_stays_finite": "bad gravity and bad input per state",
    "test_stress.py::test_chunks_bound_device_memory": "the compaction tests",
    # the Pallas kernels, interpreted on the CPU (one equality run per dtype and the lowering stay)
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float64-random2-1]": "[float64-pushed-1]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float64-random2-4]": "[float64-pushed-1]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float64-random4-1]": "[float64-pushed-1]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float64-hanging-1]": "[float64-pushed-1]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float64-hanging-4]": "[float64-pushed-1]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float32-random2-1]": "[float32-hanging-4]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float32-random2-4]": "[float32-hanging-4]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float32-random4-1]": "[float32-hanging-4]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float32-pushed-1]": "[float32-hanging-4]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float32-hanging-1]": "[float32-hanging-4]",
    "test_kernel_loop.py::test_kernel_gradients_equal_the_xla_loops": "the replay's gradients (test_gradients)",
    "test_kernel_loop.py::test_kernel_loops_under_vmap": "the loop runtime under vmap",
    "test_kernel_loop.py::test_engine_kernels_lower_to_triton[float32]": "[float64]",
    "test_kernel_loop.py::test_flywheel_states_use_xla_loops": "the flywheel against the oracle",
    "test_bench.py::test_the_tableau_and_highs_solve_the_same_lp": "test_simplex against HiGHS",
}


def pytest_collection_modifyitems(session, config, items):
  rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
  items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order within a file kept
  for item in items:
    node = item.nodeid.split("/")[-1]
    if node in EXTENDED or node.split("::")[0] in EXTENDED:
      item.add_marker(pytest.mark.extended)


#: Memory mappings of this process past which a finished test clears JAX's caches (see below).
MAX_MAPS = int(os.environ.get("CAPJAX_TEST_MAX_MAPS", "30000"))


def _n_maps() -> int:
  try:
    with open("/proc/self/maps") as f:
      return sum(1 for _ in f)
  except OSError:  # not Linux
    return 0


@pytest.fixture(autouse=True)
def _release_compiled_programs():
  """Frees the compiled programs of a process before they exhaust its memory mappings.

  Each compiled capjax program holds about 2,600 memory mappings on XLA:CPU
  (jax 0.10.2, counted in /proc/self/maps), and Linux caps a process at
  ``vm.max_map_count`` (65,530 by default). A suite worker was seen at 62,330,
  and the tests whose workers died of SIGSEGV inside ``backend_compile`` were
  the same three in two full runs, each passing alone. ``jax.clear_caches()`` frees them (8,350 mappings after 3
  compilations, 538 after clearing), at the price of compiling again what a
  later test would have reused.
  """
  yield
  if _n_maps() > MAX_MAPS:
    import gc
    jax.clear_caches()
    gc.collect()


# With CAPJAX_TEST_COMPILE_LOG set, every test appends "<nodeid> <seconds in XLA's
# backend compile> <compiles>" to that file: on the 2-core CI machine most of the
# suite's time is compilation, and this says which tests pay it.
_COMPILE_LOG = os.environ.get("CAPJAX_TEST_COMPILE_LOG")
_compile_time = [0.0, 0]

if _COMPILE_LOG:
  def _count_compile(event, duration, **_):
    if event == "/jax/core/compile/backend_compile_duration":
      _compile_time[0] += duration
      _compile_time[1] += 1
  jax.monitoring.register_event_duration_secs_listener(_count_compile)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
  start = list(_compile_time)
  yield  # setup (module fixtures included), call and teardown
  if _COMPILE_LOG:
    with open(_COMPILE_LOG, "a") as f:
      f.write(f"{item.nodeid} {_compile_time[0] - start[0]:.2f} {_compile_time[1] - start[1]}\n")


@pytest.fixture(autouse=True)
def _restore_environment():
  """Puts ``os.environ`` back as it was before the test (``capjax.cli.main`` edits ``XLA_FLAGS``)."""
  before = dict(os.environ)
  yield
  if dict(os.environ) != before:
    os.environ.clear()
    os.environ.update(before)


def load_script(name: str):
  """The module of ``scripts/<name>.py`` (scripts are not a package), for end-to-end tests."""
  import importlib.util
  from pathlib import Path
  path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
  spec = importlib.util.spec_from_file_location(name, path)
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  return mod
