"""capjax/_loop.py: the engine's loops as Pallas kernels (``Execution.kernel_block``) against its XLA loops.

Off a GPU the kernels run in Pallas's interpret mode (the same kernel evaluated
by XLA), so these tests check the kernel path's semantics (padding, one-hot
reads, the per-block loop, every stage) on the CPU; that it also lowers to
Triton for a GPU is checked by lowering for the ``cuda`` platform.
"""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import capjax
from capjax import Status, _loop, scenarios

from test_gradients import _hanging, _pushed_towards_support

XLA = capjax.Execution(kernel_block=0)


def _toy_loop(x, flag, block):
  """A per-state loop with odd shapes and a bool leaf: halve ``x`` until ``|x|`` sums below a per-state bound."""

  class C(NamedTuple):
    x: jax.Array  # (B, 3, 5)
    flag: jax.Array  # (B,) bool, flips every step
    n_iter: jax.Array

  def body(c, bound):
    done = jnp.sum(jnp.abs(c.x), axis=(1, 2)) < bound
    # (the kernel pads x with zeros: a body must keep padding inert, as halving does)
    return C(x=jnp.where(done[:, None, None], c.x, 0.5 * c.x), flag=~c.flag, n_iter=c.n_iter + 1)

  running = lambda c: ~c.flag | (c.n_iter < 3) | (jnp.sum(jnp.abs(c.x), axis=(1, 2)) >= 2.0)
  c = C(x=x, flag=flag, n_iter=jnp.zeros(x.shape[0], jnp.int32))
  bound = (2.0 + jnp.arange(x.shape[0], dtype=x.dtype) % 3,)
  live = lambda c: running(c) & (c.n_iter < 40)
  return _loop.masked_while(live, body, c, bound, block=block)


@pytest.mark.parametrize("block", [1, 4, 8])
def test_masked_while_matches_the_xla_loop(block):
  # 13 states: the batch is padded to a multiple of the block, every dimension to a power of two.
  x = jax.random.normal(jax.random.PRNGKey(0), (13, 3, 5)) * jnp.arange(1, 14)[:, None, None]
  flag = jnp.arange(13) % 2 == 0
  want, got = _toy_loop(x, flag, 0), _toy_loop(x, flag, block)
  for a, b in zip(want, got):
    assert a.shape == b.shape and a.dtype == b.dtype
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert len(set(np.asarray(want.n_iter).tolist())) > 3  # the states stop after different counts


def test_when_branches_once_per_batch():
  fn = lambda x, y: (2.0 * x + y, jnp.sum(x))
  default = lambda x, y: (x, y)
  x = jnp.arange(12.0).reshape(4, 3)
  y = jnp.arange(4.0) - 1.5
  want = jax.vmap(fn)(x, y)
  # Unbatched: a cond.
  for p, f in ((True, fn), (False, default)):
    for a, b in zip(_loop.when(jnp.asarray(p), fn, default, x[1], y[1]), f(x[1], y[1])):
      np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  vm = jax.jit(jax.vmap(lambda p, x, y: _loop.when(p, fn, default, x, y)))
  # Vmapped: fn for the whole batch if any state needs it, else default; y unbatched is broadcast.
  got = vm(jnp.array([False, True, False, False]), x, y)
  for a, b in zip(got, want):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  got = vm(jnp.zeros(4, bool), x, y)
  np.testing.assert_array_equal(np.asarray(got[0]), np.asarray(x))
  np.testing.assert_array_equal(np.asarray(got[1]), np.asarray(y))
  unb = jax.vmap(lambda p, x: _loop.when(p, fn, None, x, y[0]))(jnp.zeros(4, bool), x)
  assert all(not np.any(np.asarray(a)) for a in unb)  # default None: zeros
  # One branch for the batch, not both branches selected lane by lane.
  text = str(jax.make_jaxpr(jax.vmap(lambda p, x, y: _loop.when(p, fn, default, x, y)))(
      jnp.zeros(4, bool), x, y))
  assert "cond[" in text and "select_n" not in text


def _cases():
  """States that reach every stage: random stances (walk, static interval), C3.2 (walk back, repair), C3.3."""
  st2 = scenarios.random_multi_contact(jax.random.PRNGKey(5), 300, 2)
  st4 = scenarios.random_multi_contact(jax.random.PRNGKey(6), 300, 4)
  return {"random2": st2, "random4": st4, "pushed": _pushed_towards_support("s2", 400, seed=11),
          "hanging": _hanging(300, seed=0)}


@pytest.fixture(scope="module")
def cases():
  return _cases()


def _run(state, dtype, execution, config=capjax.Config()):
  cast = lambda x: jnp.asarray(x, dtype) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else x
  state = jax.tree_util.tree_map(cast, state)
  return jax.tree_util.tree_map(np.asarray, capjax.capturability(state, config=config, execution=execution))


# Blocks of 1 (a GPU's default) and of 4.
@pytest.mark.parametrize("name,block", [("random2", 1), ("random4", 1), ("pushed", 1), ("hanging", 1),
                                        ("random2", 4), ("hanging", 4)])
@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_engine_kernels_equal_the_xla_loops(cases, name, block, dtype):
  state = cases[name]
  if name == "random2":  # zero-velocity and invalid states go through the kernels too
    vel = np.asarray(state.com_vel).copy()
    vel[:10] = 0.0
    com = np.asarray(state.com).copy()
    com[10:15] = np.nan
    state = dataclasses.replace(state, com=jnp.asarray(com), com_vel=jnp.asarray(vel))
  want = _run(state, dtype, XLA)
  got = _run(state, dtype, capjax.Execution(kernel_block=block))
  same = want.status == got.status
  # The kernels read by one-hot sums (exact) but XLA compiles their arithmetic apart: ties may break the
  # other way after a rounding, so a few states may take another path (another status, or other pivot
  # counts for the same result: below).
  assert same.mean() >= 0.995, np.flatnonzero(~same)
  assert np.mean(want.capturable == got.capturable) >= 0.995
  tol = 1e-9 if dtype == jnp.float64 else 1e-4
  for f in ("margin", "alpha_end", "stop_time", "s_min", "s_max"):
    a, b = getattr(want, f)[same], getattr(got, f)[same]
    np.testing.assert_allclose(b, a, rtol=tol, atol=tol, err_msg=f)
  # Pivot counts for the same status: not a contract (the results above are), but a kernel that took another
  # path on many states would show here. Degenerate vertices tie on the last bits, and a kernel is another
  # program: in the shipped configuration (XLA's default optimizer level) 57-94% of the states took the same
  # number of pivots and 95-99% within 2, the rest up to 18 more or fewer (one float32 state of 300; the
  # hanging states' restarts the most often; 2026-12-25).
  d = np.abs(got.n_pivots[same].astype(int) - want.n_pivots[same])
  assert np.median(d) == 0 and np.mean(d <= 2) >= 0.9, np.unique(d, return_counts=True)
  statuses = set(want.status.tolist())
  need = {"random2": {Status.ZERO_VELOCITY, Status.INVALID_INPUT, Status.C1, Status.C3_1},
          "random4": {Status.C1, Status.C3_1}, "pushed": {Status.C3_2_1},
          "hanging": {Status.C3_3_CAPTURABLE, Status.C3_3_NOT_CAPTURABLE}}[name]
  assert need <= statuses, (need, statuses)


def test_kernel_gradients_equal_the_xla_loops(cases):
  state = jax.tree_util.tree_map(lambda x: x[:64], cases["pushed"])

  def grad(ex):
    f = lambda com, vel: jnp.sum(capjax.capturability(com, vel, state.contacts, state.mass, execution=ex).margin)
    return jax.grad(f, argnums=(0, 1))(state.com, state.com_vel)

  for a, b in zip(grad(XLA), grad(capjax.Execution(kernel_block=2))):
    assert np.any(np.asarray(a) != 0)
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-9, atol=1e-12)


def test_flywheel_states_use_xla_loops(cases):
  # A flywheel's 7-row tableau has no power-of-two shape: the kernel option falls back to XLA loops.
  state = jax.tree_util.tree_map(lambda x: x[:50], cases["random2"])
  fw = capjax.Config(angular_momentum_rate_max=20.0)
  want = _run(state, jnp.float64, capjax.Execution(kernel_block=0), fw)
  got = _run(state, jnp.float64, capjax.Execution(kernel_block=4), fw)
  np.testing.assert_array_equal(want.status, got.status)
  np.testing.assert_array_equal(want.margin, got.margin)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_engine_kernels_lower_to_triton(monkeypatch, dtype):
  """Every loop of the engine lowers to a Triton call for a GPU, on a machine without one."""
  pytest.importorskip("jax.experimental.pallas.triton")
  monkeypatch.setattr(_loop, "_interpret", lambda: False)
  st = scenarios.random_multi_contact(jax.random.PRNGKey(3), 4, 2)
  spec = jax.tree_util.tree_map(
      lambda x: jax.ShapeDtypeStruct((1000,) + x.shape[1:], dtype if x.dtype == jnp.float64 else x.dtype), st)
  f = jax.jit(lambda s: capjax.capturability(s, execution=capjax.Execution(kernel_block=1, chunk_size=1000)))
  text = f.trace(spec).lower(lowering_platforms=("cuda",)).as_text()
  # stage 1's walk, the static interval, the walk back, the margin's repair, the C3.3 restarts' walk
  assert text.count("__gpu$xla.gpu.triton") == 5


def test_kernel_loops_under_vmap(monkeypatch):
  """One state per call, vmapped (as an RL env step is): the kernels' batching gives the XLA loops' results."""
  st = scenarios.random_multi_contact(jax.random.PRNGKey(4), 16, 2)
  run = lambda ex: jax.jit(jax.vmap(lambda s: capjax.capturability(s, execution=ex)))
  want, got = run(XLA)(st), run(capjax.Execution(kernel_block=1))(st)
  np.testing.assert_array_equal(np.asarray(got.status), np.asarray(want.status))
  np.testing.assert_allclose(np.asarray(got.margin), np.asarray(want.margin), rtol=1e-9, atol=1e-12)
  # and the vmapped kernels lower to Triton calls for a GPU (a new Execution: capturability's cache has the others)
  monkeypatch.setattr(_loop, "_interpret", lambda: False)
  spec = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), st)
  text = run(capjax.Execution(kernel_block=1, kernel_warps=2)).trace(spec).lower(lowering_platforms=("cuda",)).as_text()
  assert text.count("__gpu$xla.gpu.triton") == 5


def test_kernel_config():
  ex = capjax.Execution()
  assert ex.kernel(jnp.float32, "gpu") == 1
  assert ex.kernel(jnp.float64, "gpu") == 1
  assert ex.kernel(jnp.float32, "cpu") == 0
  assert ex.kernel(jnp.float32, "gpu", flywheel=True) == 0
  assert capjax.Execution(kernel_block=8).kernel(jnp.float64, "cpu") == 8
  # The deprecated aliases on Config still work.
  assert capjax.Config(kernel_block=8).kernel(jnp.float64, "cpu") == 8 and capjax.Config().kernel(None, "gpu") == 1
  st = scenarios.random_multi_contact(jax.random.PRNGKey(3), 2, 2)
  jaxpr = lambda ex: str(jax.make_jaxpr(lambda s: capjax.capturability(s, execution=ex))(st))
  assert "pallas_call" in jaxpr(capjax.Execution(kernel_block=2)) and "pallas_call" not in jaxpr(XLA)
  for bad in (dict(kernel_block=3), dict(kernel_block=-2), dict(kernel_warps=0)):
    with pytest.raises(ValueError, match="kernel"):
      capjax.capturability(st, execution=capjax.Execution(**bad))
    with pytest.raises(ValueError, match="kernel"):
      capjax.capturability(st, config=capjax.Config(**bad))
  with pytest.raises(ValueError, match="power of two"):
    _loop.masked_while(None, None, None, block=6)
