"""Garbage at scale, host-side chunking, and the iteration caps."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import Status

REPO = Path(__file__).resolve().parents[1]


def test_garbage_at_batch_1e5_stays_finite():
  rng = np.random.default_rng(0)
  n, k = 100_000, 8
  pts = rng.normal(size=(n, k, 3)) * rng.choice([0.01, 1, 100], size=(n, 1, 1))
  nrm = rng.normal(size=(n, k, 3))
  nrm[rng.random((n, k)) < 0.02] = 0.0
  mu = rng.uniform(0.01, 2.0, (n, k))
  mu[rng.random((n, k)) < 0.002] = -0.3
  mask = rng.random((n, k)) < 0.8
  com = rng.normal(size=(n, 3)) * 2
  vel = rng.normal(size=(n, 3)) * rng.choice([0, 1e-12, 1, 50], size=(n, 1))
  bad = rng.random(n) < 0.01
  com[bad, 0] = np.nan
  vel[rng.random(n) < 0.01, 1] = np.inf
  # Through jit, where values are tracers: no boundary errors, only statuses.
  f = jax.jit(lambda *a: capjax.capturability(a[0], a[1], capjax.make_contacts(a[2], a[3], a[4], a[5])))
  res = jax.tree_util.tree_map(np.asarray, f(com, vel, pts, nrm, mu, mask))
  for leaf in jax.tree_util.tree_leaves(res):
    assert leaf.shape[0] == n and np.all(np.isfinite(leaf))
  st = res.status
  assert np.all(np.isin(st, [s.value for s in Status]))
  assert np.all(st[bad] == Status.INVALID_INPUT)
  active_bad_mu = np.any(mask & (mu <= 0), axis=1)
  assert np.all(st[active_bad_mu] == Status.INVALID_INPUT)
  airborne = ~mask.any(axis=1) & ~active_bad_mu & ~bad
  assert np.all(np.isin(st[airborne], [Status.NO_CONTACT, Status.INVALID_INPUT]))  # (or other garbage)
  assert np.all(~res.capturable[np.isin(st, [Status.INVALID_INPUT, Status.NO_CONTACT])])
  assert np.all(res.margin[np.isin(st, [Status.INVALID_INPUT, Status.NO_CONTACT])] == 0)
  assert np.all(res.margin[res.capturable] >= 0) and np.all(res.margin[~res.capturable] <= 0)
  # Most garbage is valid input: the algorithm itself ran on it.
  assert np.mean(st == Status.INVALID_INPUT) < 0.2
  print(dict(zip(*np.unique(st, return_counts=True))))


def test_bad_gravity_marks_only_its_own_state():
  # Per-state gravity: a NaN or zero vector in one state is that state's INVALID_INPUT (it once
  # marked the whole batch; a zero vector gave NaN pivots and a made-up C1); the others keep the
  # verdicts of an all-good batch, and nothing, derivatives included, is NaN.
  st = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(1), 6, 2)
  g = np.tile([0.0, 0.0, -9.81], (6, 1))
  g[1] = np.nan
  g[4] = 0.0
  f = jax.jit(lambda com, g: capjax.capturability(com, st.com_vel, st.contacts, st.mass, gravity=g))
  good = f(st.com, np.tile([0.0, 0.0, -9.81], (6, 1)))
  res = f(st.com, g)
  status = np.asarray(res.status)
  assert status[1] == status[4] == Status.INVALID_INPUT
  keep = [0, 2, 3, 5]
  assert not np.any(np.asarray(good.status)[keep] == Status.INVALID_INPUT)
  for x, y in zip(jax.tree_util.tree_leaves(good), jax.tree_util.tree_leaves(res)):
    np.testing.assert_array_equal(np.asarray(x)[keep], np.asarray(y)[keep])
  for leaf in jax.tree_util.tree_leaves(res):
    assert np.all(np.isfinite(np.asarray(leaf)))
  grad = jax.grad(lambda com: jnp.sum(f(com, g).margin))(st.com)
  assert np.all(np.isfinite(np.asarray(grad))) and np.all(np.asarray(grad)[[1, 4]] == 0.0)
  # Where the values are concrete, a zero gravity is the caller's mistake: an error at the boundary.
  with pytest.raises(ValueError, match="gravity must not vanish"):
    capjax.capturability(st.com, st.com_vel, st.contacts, st.mass, gravity=g)
  with pytest.raises(ValueError, match="gravity must not vanish"):
    capjax.capturability(st, gravity=(0.0, 0.0, 0.0))


def test_chunked_equals_one_call_and_keeps_order(testdata):
  s = "s4"
  d = {k[len(s) + 1:]: v for k, v in testdata.items() if k.startswith(s + "_")}
  ct = capjax.make_contacts(d["points"], d["normals"], d["mu"][:, None])
  whole = capjax.capturability(d["com"], d["com_vel"], ct, d["mass"])
  seen = []
  part = capjax.capturability_chunked(d["com"], d["com_vel"], ct, d["mass"], chunk_size=37,
                                      on_chunk=lambda start, real, t: seen.append((start, real)))
  assert seen == [(i, min(37, 100 - i)) for i in range(0, 100, 37)]
  for f in ("status", "capturable"):  # n_pivots may differ by a degenerate pivot or two
    np.testing.assert_array_equal(getattr(part, f), np.asarray(getattr(whole, f)))
  for f in ("margin", "alpha_end", "final_com", "stop_time"):  # other chunk shapes may round differently
    np.testing.assert_allclose(getattr(part, f), np.asarray(getattr(whole, f)), rtol=1e-9, atol=1e-12)


def test_compacting_the_loops_tails_changes_no_result():
  # 3 contacts: every stage runs, C3.3 restarts included; a low cap puts some states in MAX_ITERATIONS
  # while they are in the compacted tail.
  st = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(7), 512, 3)
  config = capjax.Config(max_iterations=30)
  compact = capjax.Execution(chunk_size=256, compact=4, compact_levels=2)
  assert compact.compact_sizes(256) == (64, 16)
  a = capjax.capturability(st, config=config, execution=capjax.Execution(chunk_size=256))
  b = capjax.capturability(st, config=config, execution=compact)
  status = np.asarray(a.status)
  assert np.sum(status == Status.MAX_ITERATIONS) > 0 and np.sum(status != Status.MAX_ITERATIONS) > 400
  assert len(np.unique(status)) >= 4
  for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _state_shapes(n, k, dtype):
  """Shapes of ``n`` states with ``k`` contact points: (com, com_vel, contacts), for lowering only."""
  s = lambda *shape, d=dtype: jax.ShapeDtypeStruct(shape, d)
  return (s(n, 3), s(n, 3), capjax.Contacts(points=s(n, k, 3), normals=s(n, k, 3), mu=s(n, k),
                                            mask=s(n, k, d=jnp.dtype(bool))))


def test_chunks_bound_device_memory():
  # Execution.bytes_per_state is a fit to XLA's buffer assignment; held against a compiled program here
  # (a chunk of 4,096 states, compacted like large batches), so a change of the engine's memory shows.
  for dtype, contacts, flywheel in ((jnp.float64, 2, 0.0), (jnp.float32, 3, 50.0)):
    n, k = 4096, 4 * contacts
    config, ex = capjax.Config(angular_momentum_rate_max=flywheel), capjax.Execution(chunk_size=n)
    shapes = _state_shapes(n, k, dtype) + (jax.ShapeDtypeStruct((n,), dtype),)
    fn = jax.jit(lambda com, vel, c, mass: capjax.capturability(com, vel, c, mass, config=config, execution=ex))
    m = fn.lower(*shapes).compile().memory_analysis()
    measured = (m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes) / n
    assert measured == pytest.approx(ex.bytes_per_state(dtype, k, flywheel=flywheel > 0), rel=0.02)
  # An accelerator's default chunk: the largest power of two up to 2**20 within 7 GB.
  ex = capjax.Execution()
  for fw in (False, True):
    for dtype in (jnp.float32, jnp.float64):
      for k in range(1, 65):
        kernel = ex.kernel(dtype, "gpu", fw) > 0  # the loops as kernels hold twice as much per state
        chunk, size = ex.chunk(dtype, k, backend="gpu", flywheel=fw), ex.bytes_per_state(dtype, k, kernel, fw)
        assert chunk * size <= 7e9 and (chunk == 1 << 20 or 2 * chunk * size > 7e9)
  two_feet = capjax.Execution()
  assert two_feet.chunk(jnp.float32, 8, backend="gpu") == 1 << 19  # kernels: 1e6 states in 2 chunks
  assert capjax.Execution(kernel_block=0).chunk(jnp.float32, 8, backend="gpu") == 1 << 20  # XLA loops: in one
  assert two_feet.chunk(jnp.float64, 8, backend="gpu") == 1 << 18
  assert two_feet.chunk(backend="gpu") == 1 << 20 and two_feet.chunk(jnp.float64, 8, backend="cpu") == 1024
  assert capjax.Execution(chunk_size=3000).chunk(jnp.float64, 64, backend="gpu") == 3000
  # The deprecated aliases on Config give the same.
  assert capjax.Config(chunk_size=3000).chunk(jnp.float64, 64, backend="gpu") == 3000
  assert capjax.Config().chunk(jnp.float32, 8, backend="gpu") == 1 << 19


def test_gradient_over_several_chunks_runs():
  # A gradient over 8 chunks, run in a subprocess with a time limit: with each chunk under jax.checkpoint
  # (2026-12-21) this run deadlocked on XLA:CPU (all threads waiting, no CPU used, for 20 minutes) where it
  # takes about 2.5 s after a 50 s compilation; the checkpoint is gone, and this keeps it from coming back
  # unnoticed (the other gradient tests fit one chunk).
  cmd = [sys.executable, str(REPO / "scripts" / "memory.py"), "--sizes", "8192", "--chunk", "1024", "--dtypes",
         "float64", "--grad", "--run"]
  try:
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=REPO)
  except subprocess.TimeoutExpired:
    pytest.fail("jax.grad over 8 chunks of 1,024 states did not finish in 900 s")
  assert out.returncode == 0, out.stderr[-2000:]
  row = [ln for ln in out.stdout.splitlines() if ln.startswith("| 8,192 |")]
  assert len(row) == 1 and row[0].split("|")[11].strip() != "n/a", out.stdout  # the warm run was timed


def test_compaction_defaults_and_errors(monkeypatch):
  auto = capjax.Execution()
  # On CPU: on for calls of 4,096 states or more, in the chunks they are split into, one gather deep.
  assert auto.compact_sizes(256, 4096) == (64,) and auto.compact_sizes(256, 4095) == ()
  assert capjax.Execution(compact_levels=2).compact_sizes(256, 4096) == (64, 16)
  assert capjax.Execution(compact=0).compact_sizes(256, 10**6) == ()
  # On an accelerator (measured there at 1e6 states): on from 2**18 states.
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  assert auto.compact_sizes(1 << 18, 1 << 18) == (1 << 16, 1 << 14)
  assert auto.compact_sizes((1 << 18) - 1, (1 << 18) - 1) == ()
  monkeypatch.undo()
  assert capjax.Execution(compact=8).compact_sizes(100) == (12,)  # no sub-batch under 8 states
  st = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(0), 4, 2)
  for bad in (-1, 1, 2.5):
    with pytest.raises(ValueError, match="Execution.compact"):
      capjax.capturability(st, execution=capjax.Execution(compact=bad))
    with pytest.raises(ValueError, match="Execution.compact"):  # the deprecated alias on Config
      capjax.capturability(st, config=capjax.Config(compact=bad))
  for bad in (0, 3, 1.0, True):
    with pytest.raises(ValueError, match="Execution.compact_levels"):
      capjax.capturability(st, execution=capjax.Execution(compact_levels=bad))
