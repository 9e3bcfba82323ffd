"""Shared fixtures: float64 by default, the outside test data, oracle runs."""

import os
from pathlib import Path

# XLA:CPU compiles the suite's programs with LLVM's optimizer off unless the caller's XLA_FLAGS says otherwise
# (subprocesses inherit it). Most of the suite's time is compilation, of small batches: at level 0 a two-contact
# engine of 512 states compiled in 5.95 s instead of 11.68 s and ran in 0.31 s instead of 0.07 s (scripts/
# compile_time.py, 2-core AMD EPYC, 2026-12-22). Benchmarks, scripts and users keep XLA's default level.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
  os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

# The suite keeps XLA's thunks for the engine's loops (capjax/_cpu_flags.py, and chunks of 1,024 on the CPU): at
# optimizer level 0 one function per loop and the thunks round differently, and the suite's tie-sensitive
# comparisons of two programs (the kernels against the XLA loops: pivot counts on 93.5% instead of 99% of
# pushed states) were calibrated with thunks. tests/test_cpu_flags.py runs the option in fresh processes at
# XLA's default level, where it changes no result bit.
os.environ.setdefault("CAPJAX_CPU_FLAGS", "0")

import jax  # noqa: E402

# Tests compare against a float64 oracle; float32 runs cast their inputs.
jax.config.update("jax_enable_x64", True)
# The CLI's persistent compilation cache stays off in tests (and their subprocesses), whatever the
# caller's environment says, unless a test names one (see the README on the cache and XLA:CPU aborts).
os.environ["CAPJAX_COMPILE_CACHE"] = "none"

import numpy as np  # noqa: E402
import pytest  # noqa: E402

TESTDATA = Path(__file__).resolve().parents[1].parent / "shared" / "testdata" / "capturability_cases.npz"
SETTINGS = {"s2c": (2, True), "s2": (2, False), "s3": (3, False), "s4": (4, False)}

#: States per setting in the engine-vs-oracle comparison (the acceptance bar is 2000).
N_RANDOM = int(os.environ.get("CAPJAX_TEST_N", "2000"))


@pytest.fixture(scope="session")
def testdata():
  if not TESTDATA.exists():
    pytest.skip(f"outside test data not found at {TESTDATA}")
  return dict(np.load(TESTDATA))


# CI's crash fallback (.ci/run) reruns only the tests a crashed worker (or a
# crashed run) did not finish: with CAPJAX_TEST_PROGRESS set, every collected,
# crashed and finished test is appended to that file as it happens.
_PROGRESS = os.environ.get("CAPJAX_TEST_PROGRESS")


# The costliest test files first (by compile time per file, measured with
# CAPJAX_TEST_COMPILE_LOG on the project's 2-core AMD EPYC): CI runs them with ``-n 2 --dist loadfile``, one file
# per worker at a time, so a heavy file drawn last would leave the other worker
# idle for its length. The rest keep pytest's order. pytest-xdist would by
# default hand out the files with the most tests first (the 201 cheap ones of
# test_simplex.py, and test_gradients.py's 11 among the last): pytest_configure
# turns that off.
HEAVY_FIRST = ("test_gradients.py", "test_balance.py", "test_capturability.py", "test_api.py", "test_kernel_loop.py",
               "test_paper_experiment.py", "test_notebooks.py", "test_cli.py", "test_stress.py",
               "test_paper_analysis.py", "test_mjx.py", "test_degenerate.py", "test_rl.py")


def pytest_configure(config):
  if hasattr(config.option, "loadscopereorder"):  # pytest-xdist >= 3.6
    config.option.loadscopereorder = False


#: Tests left out of CI's run (README: ``-m "not extended"``; ``pytest -m extended`` runs them):
#: the costliest whose ground another test of the CI run covers. The numbers are each test's
#: seconds of XLA compilation (CAPJAX_TEST_COMPILE_LOG, 2-core AMD EPYC, in a trial run with
#: XLA's LLVM optimizer off; at the default level compiling takes longer), 1,001 s in all; in
#: parentheses what stays. The whole suite ran past CI's 90 minutes.
EXTENDED = {
    # 80-100 s each (the 2-contact settings stay, s2c and s2 sharing their compilations)
    "test_gradients.py::test_directional_derivatives_match_central_differences[s3]",
    "test_gradients.py::test_directional_derivatives_match_central_differences[s4]",
    "test_gradients.py::test_c32_derivatives_match_central_differences[s3]",
    "test_gradients.py::test_c32_derivatives_match_central_differences[s4]",
    # 91 s, 63 s (the analysis variants' QPs vs Clarabel, test_paper_analysis's trials; the trial loop's other tests)
    "test_balance.py::test_straight_path_and_zero_angular_momentum_trials_keep_their_constraint",
    "test_balance.py::test_a_qp_left_unsolved_step_after_step_ends_the_trial",
    # 98 s, 67 s (test_degenerate's duplicated contacts, test_api's masked contacts and mass)
    "test_properties.py::test_permutation_and_masked_or_duplicate_contacts",
    "test_properties.py::test_mass_scaling",
    # 40 s, 50 s (the 2-contact settings)
    "test_baselines.py::test_support_polygon_membership_matches_robustness_lp[s3]",
    "test_baselines.py::test_support_polygon_membership_matches_robustness_lp[s4]",
    # 53 s, 39 s (the 2-contact settings)
    "test_capturability.py::test_flywheel_agrees_with_reference[s3-10.0]",
    "test_capturability.py::test_flywheel_agrees_with_reference[s4-60.0]",
    # 42 s ([s2c]), 37 s (the plain and batch solves), 45 s (test_api's one compilation per shape)
    "test_api.py::test_grad_of_margin_matches_finite_differences[s3]",
    "test_qp.py::test_warm_start_converges_faster_and_to_the_same_point",
    "test_degenerate.py::test_verdict_does_not_depend_on_the_batch_size",
    # Added 2026-12-22, when CI's run of the rest passed its 5,400 s (5,239 s on the 2-core AMD EPYC); each
    # test's whole seconds in that day's suite run with XLA's optimizer off (see above), 873 s in all.
    # 195 s (test_cli's humanoid job and notebook 03 label MJX rollouts end to end; test_mjx's keyframe and
    # rest-state tests cover every scene's contacts)
    "test_mjx.py::test_every_scene_short_rollout_labelled",
    # 161 s (test_balance's paused run: the same checkpoints resumed to the uninterrupted result; the parts merge)
    "test_paper_experiment.py::test_a_paused_run_resumes_on_the_same_command",
    # 102 s, 98 s, 78 s (the 2-contact settings; membership: s2)
    "test_baselines.py::test_support_polygon_distances_match_reference_polygon[s3]",
    "test_baselines.py::test_support_polygon_distances_match_reference_polygon[s4]",
    "test_baselines.py::test_support_polygon_membership_matches_robustness_lp[s2c]",
    # 32 s, 40 s, 30 s (float64 at both block sizes on every case; float32 on the hanging states and random2-4)
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float32-random4-1]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float32-pushed-1]",
    "test_kernel_loop.py::test_engine_kernels_equal_the_xla_loops[float32-random2-1]",
    # 73 s ([float64]; float32 against the oracle: test_capturability)
    "test_cli.py::test_label_matches_direct_call[float32]",
    # 64 s (test_balance's paused run queues 5 states through 4 lanes)
    "test_balance.py::test_queued_trials_match_one_batch",
}


def pytest_collection_modifyitems(session, config, items):
  rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
  items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: order within a file kept
  for item in items:
    if item.nodeid.split("/")[-1] in EXTENDED:
      item.add_marker(pytest.mark.extended)


def pytest_collection_finish(session):
  if _PROGRESS:
    with open(_PROGRESS, "a") as f:
      f.writelines(f"collected {item.nodeid}\n" for item in session.items)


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
  and the tests whose workers died of SIGSEGV inside ``backend_compile`` (the
  crashes .ci/run retries) were the same three in two full runs, each passing
  alone. ``jax.clear_caches()`` frees them (8,350 mappings after 3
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


def pytest_runtest_logreport(report):
  if not _PROGRESS:
    return
  with open(_PROGRESS, "a") as f:
    if report.failed:
      # pytest-xdist reports a test whose worker died with when="???" (and runs it
      # again in the replacement worker): a crash, not a failure of the test.
      f.write(f"{'crashed' if report.when == '???' else 'failed'} {report.nodeid}\n")
    if report.when == "teardown":
      f.write(f"done {report.nodeid}\n")


def load_script(name: str):
  """The module of ``scripts/<name>.py`` (scripts are not a package), for end-to-end tests."""
  import importlib.util
  from pathlib import Path
  path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
  spec = importlib.util.spec_from_file_location(name, path)
  mod = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(mod)
  return mod
