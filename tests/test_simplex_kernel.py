"""The Pallas kernel of the two-phase primal simplex against ``jax.vmap(simplex.solve)``.

On this CPU the kernel runs in Pallas's interpret mode: the same kernel body,
evaluated by XLA, so equality here checks the kernel's algorithm (pricing, ratio
test, ties, Bland, freezing finished lanes, padding); that it also lowers to
Triton for a GPU is checked without one by lowering for the ``cuda`` platform.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from capjax import scenarios, simplex, simplex_kernel
from capjax.capturability import walk_lp_data
from capjax.types import Config


@pytest.fixture(scope="module")
def stances():
  """250 random stances of 4 contacts, each with its CoM velocity and 3 random directions: 1,000 (state, ``v``).

  One sampling serves every test (compiling the sampler is most of this file's time); the 2-contact LPs are
  those of the first two contacts (their generators are the wrench matrix's first 32 columns).
  """
  st = scenarios.random_multi_contact(jax.random.PRNGKey(7), 250, 4, dtype=jnp.float64)
  v = jnp.concatenate([st.com_vel[:, None], jax.random.normal(jax.random.PRNGKey(8), (250, 3, 3))], 1)
  st = jax.tree_util.tree_map(lambda x: jnp.repeat(x, 4, axis=0), st)
  return st, v.reshape(1000, 3) / jnp.linalg.norm(v.reshape(1000, 3), axis=-1, keepdims=True)


def _stance_lps(stances, dtype, n_contacts=4, flywheel=None, n=None):
  """LP (25) at ``alpha = 0`` of the first ``n`` stances along their directions: ``(W, a, b0)`` in ``dtype``."""
  st, v = jax.tree_util.tree_map(lambda x: x[:n], stances)
  g_hat = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), st.com.shape)
  fly = None if flywheel is None else jnp.full(st.com.shape[:-1], flywheel)
  W, a, b0, _ = walk_lp_data(st.contacts, st.com, v, g_hat, fly)
  if flywheel is None:
    W = W[..., :4 * 4 * n_contacts]
  return tuple(jnp.asarray(x, dtype) for x in (W, a, b0))


def _gaussian_lps(n, seed, dtype):
  """Random dense LPs: about half of them infeasible, some unbounded (statuses stance LPs rarely reach), and a
  third near-degenerate (``b0`` a sparse combination of columns, perturbed far below ``tol``), whose ratio
  tests tie within ``tol`` but not exactly, so the tie-breaking rules decide the walk."""
  rng = np.random.default_rng(seed)
  W = rng.normal(size=(n, 6, 12))
  a = rng.normal(size=(n, 6)) * (rng.random((n, 1)) < 0.8)  # some without t: phase 1 alone decides
  b0 = rng.normal(size=(n, 6))
  lam = rng.exponential(size=(n, 12)) * (rng.random((n, 12)) < 0.25)
  near = np.einsum("nij,nj->ni", W, lam) + rng.normal(size=(n, 6)) * 1e-3 * Config().tol(jnp.dtype(dtype))
  b0 = np.where(np.arange(n)[:, None] % 3 == 0, near, b0)
  return tuple(jnp.asarray(x, dtype) for x in (W, a, b0))


def _both(W, a, b0, sigma=1.0, block=16, max_steps=None):
  dt = jnp.dtype(W.dtype)
  cfg = Config()
  tol, steps = cfg.tol(dt), max_steps or cfg.max_iterations
  layout = simplex.Layout(n_lam=W.shape[-1], n_rows=W.shape[-2])
  lp = jax.vmap(lambda W, a, b0: simplex.init(W, a, b0, jnp.zeros_like(b0), 0.0, sigma, tol))(W, a, b0)
  ref = jax.jit(jax.vmap(lambda lp: simplex.solve(lp, layout, tol, steps, cfg.bland_after)))(lp)
  ker = jax.jit(lambda lp: simplex_kernel.solve(lp, layout, tol, steps, cfg.bland_after, block=block))(lp)
  return ref, ker, layout


def _assert_same(ref, ker, layout):
  """The kernel's results are the loop's, up to rounding.

  Both evaluate the same steps on the same values, but the kernel's LP is narrow and XLA may compile them with
  different rounding (fused multiply-adds, vector widths): at a degenerate vertex an ulp can break a tie the other
  way (another walk to another optimal basis). So: statuses and pivot counts equal on nearly every LP, bases on
  nearly every LP of equal pivot counts, and optimal values, and the LPs where the walks agree, to rounding. The
  kernel's LP is the narrow form of the loop's (``simplex.narrow``), its padding zero.
  """
  m, n = layout.n_rows, layout.n_lam
  rs, ks = np.asarray(ref.status), np.asarray(ker.status)
  rn, kn = np.asarray(ref.n_pivots), np.asarray(ker.n_pivots)
  B = rs.shape[0]
  w = ker.lp.T.shape[-1]
  assert ker.lp.T.shape == (B, m + 2, w) and w >= n and w & (w - 1) == 0 and ks.shape == rs.shape
  assert ker.lp.basis.shape == (B, m + 2) and ker.lp.rhs0.shape == (B, m + 2)
  assert not np.any(np.asarray(ker.lp.T[..., n:])) and not np.any(np.asarray(ker.lp.basis[:, m:]))
  assert np.mean(ks == rs) >= 0.995, np.mean(ks == rs)
  assert np.mean(kn == rn) >= 0.98, np.mean(kn == rn)
  opt = (rs == simplex.OPTIMAL) & (ks == simplex.OPTIMAL)
  value = lambda s, lay: np.asarray(jax.vmap(lambda lp: simplex.t_value(lp, lay)[0])(s.lp))
  eps = 1e3 * np.finfo(np.asarray(ref.lp.T).dtype).eps
  np.testing.assert_allclose(value(ker, layout._replace(width=w))[opt], value(ref, layout)[opt], rtol=eps, atol=eps)
  same_bases = np.all(np.asarray(ker.lp.basis[:, :m]) == np.asarray(ref.lp.basis), axis=1)
  assert np.mean(same_bases[kn == rn]) >= 0.99
  both = same_bases & (kn == rn)
  want = simplex.narrow(ref.lp, layout, w)
  for name in ("T", "rhs0", "rhs1"):
    np.testing.assert_allclose(np.asarray(getattr(ker.lp, name))[both], np.asarray(getattr(want, name))[both],
                               rtol=eps, atol=eps)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
@pytest.mark.parametrize("n_contacts", [2, 4])
def test_kernel_equals_loop_on_stances(stances, dtype, n_contacts):
  ref, ker, layout = _both(*_stance_lps(stances, dtype, n_contacts))
  _assert_same(ref, ker, layout)
  assert np.mean(np.asarray(ref.status) == simplex.OPTIMAL) > 0.4  # both outcomes occur, in numbers
  assert np.asarray(ref.n_pivots).max() > 20  # and long walks occur (Bland's switch, many lanes still running)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_kernel_equals_loop_on_every_status(dtype):
  W, a, b0 = _gaussian_lps(2000, 1, dtype)
  ref, ker, layout = _both(W, a, b0, sigma=-1.0, block=8)
  _assert_same(ref, ker, layout)
  counts = np.bincount(np.asarray(ref.status), minlength=4)
  assert counts[simplex.OPTIMAL] > 100 and counts[simplex.INFEASIBLE] > 100 and counts[simplex.UNBOUNDED] > 10


def test_kernel_step_cap_and_odd_batch(stances):
  # A cap that cuts walks short (MAX_STEPS lanes frozen mid-walk) and a batch that is not a multiple of the block.
  ref, ker, layout = _both(*_stance_lps(stances, jnp.float64, n=203), block=32, max_steps=6)
  _assert_same(ref, ker, layout)
  assert np.sum(np.asarray(ref.status) == simplex.MAX_STEPS) > 20


def test_kernel_flywheel_rows(stances):
  # The flywheel's 7-row tableau of 4 contacts (9 x 83; the kernel's narrow one 9 x 73, padded to 16 x 128). Its
  # box vertices come in mirror pairs whose reduced costs tie exactly, so a rounding apart breaks such ties the
  # other way: the kernel of 2026-12-20, which pivoted the full tableau in an order of its own, took other walks on
  # about half of these LPs; simplex.solve_step's narrow pivot takes the loop's (interpret mode on the 2-core EPYC,
  # Triton on an H200).
  W, a, b0 = _stance_lps(stances, jnp.float64, flywheel=0.05, n=203)
  assert W.shape[1:] == (7, 73)
  ref, ker, layout = _both(W, a, b0, block=4)
  _assert_same(ref, ker, layout)
  assert np.sum(np.asarray(ref.status) == simplex.OPTIMAL) > 100


def test_kernel_rejects_bad_arguments():
  layout = simplex.Layout(n_lam=12)
  lp = jax.vmap(lambda W, a, b0: simplex.init(W, a, b0, jnp.zeros_like(b0), 0.0, 1.0, 1e-9))(
      *_gaussian_lps(4, 0, jnp.float64))
  with pytest.raises(ValueError, match="power of two"):
    simplex_kernel.solve(lp, layout, 1e-9, 10, 4, block=12)
  with pytest.raises(ValueError, match="lp.T must be"):
    simplex_kernel.solve(lp, simplex.Layout(n_lam=16), 1e-9, 10, 4)


def test_kernel_blocks_agree(stances):
  """One LP per instance (no mask) and blocks of several (finished lanes frozen) give the same results.

  With a cap that leaves some lanes running (``MAX_STEPS``) and an odd batch (padding lanes in the blocks)."""
  W, a, b0 = _stance_lps(stances, jnp.float64, n=201)
  cfg = Config()
  layout = simplex.Layout(n_lam=W.shape[-1])
  lp = jax.vmap(lambda W, a, b0: simplex.init(W, a, b0, jnp.zeros_like(b0), 0.0, 1.0, 1e-9))(W, a, b0)
  for cap in (cfg.max_iterations, 8):
    out = [jax.jit(lambda lp, b=b: simplex_kernel.solve(lp, layout, 1e-9, cap, cfg.bland_after, block=b))(lp)
           for b in (1, 4)]
    one, four = out
    for x, y in ((one.status, four.status), (one.n_pivots, four.n_pivots), (one.lp.basis, four.lp.basis),
                 (one.lp.T, four.lp.T), (one.lp.rhs0, four.lp.rhs0)):
      np.testing.assert_array_equal(x, y)
    status = np.asarray(out[0].status)
    if cap == 8:
      assert 10 < np.sum(status == simplex.MAX_STEPS) < 201
    else:
      assert np.sum(status == simplex.OPTIMAL) > 150


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_kernel_lowers_to_triton(dtype):
  """The kernel lowers for a GPU (Triton) on a machine without one: no op outside what Pallas's Triton backend takes."""
  pytest.importorskip("jax.experimental.pallas.triton")
  layout = simplex.Layout(n_lam=32)
  b = 1000
  lp = simplex.LP(T=jax.ShapeDtypeStruct((b, 8, layout.n_cols), dtype), basis=jax.ShapeDtypeStruct((b, 6), jnp.int32),
                  t_row=jax.ShapeDtypeStruct((b,), jnp.int32), has_t=jax.ShapeDtypeStruct((b,), jnp.bool_))
  f = jax.jit(lambda lp: simplex_kernel.solve(lp, layout, 1e-6, 120, 4, interpret=False))
  text = f.trace(lp).lower(lowering_platforms=("cuda",)).as_text()
  assert "__gpu$xla.gpu.triton" in text
