"""Sharded labelling (capjax.sharding) against the one-device calls, bitwise.

JAX fixes its device count when its CPU backend starts, long before this file
runs, so the several-device checks run in fresh processes with
``--xla_force_host_platform_device_count=4``: one for the engine
(:func:`capjax.label_sharded`), one for an MJX rollout
(:func:`capjax.sharding.label_rollout_sharded`), pinned to one core as every
MJX rollout of the tests is (see :mod:`capjax.mjx.experiment`). Both start
together, before the in-process test, and run side by side. They are mostly
XLA compilations, and those are the cost of this file; the longest is the
rollout's ``mjx.step``.

Compilations are what the checks are shaped around: most use
``Config(chunk_size=1)``, where every state is an engine chunk of its own (so
any subset of a reference batch is its own reference) and one compiled
4-device program serves every batch size, order and call count.
"""

from __future__ import annotations

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import capjax
from capjax.capturability import _capturability_flat

_COMMON = r"""
import sys
import time
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import capjax
from capjax import sharding
assert jax.device_count() == 4, jax.devices()


def same(a, b, what):
  la, ta = jax.tree_util.tree_flatten_with_path(a)
  lb, tb = jax.tree_util.tree_flatten_with_path(b)
  assert ta == tb, (what, ta, tb)
  for (path, x), (_, y) in zip(la, lb):
    x, y = np.asarray(x), np.asarray(y)
    assert x.dtype == y.dtype and x.shape == y.shape, (what, path, x.dtype, y.dtype, x.shape, y.shape)
    assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (what, path, x, y)


def compiled():
  return sharding._program.cache_info().misses


T0 = time.perf_counter()


def tick(what):  # where the time goes, shown when a check fails
  print(f"{time.perf_counter() - T0:6.1f} s  {what}", flush=True)
"""

_CORE = _COMMON + r"""
import io

from capjax._progress import Progress

# 250 random stances x 8 velocities = 2000 states.
st = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(3), 250, n_contacts=3)
rep = lambda x: np.repeat(np.asarray(x), 8, axis=0)
com, contacts = rep(st.com), jax.tree_util.tree_map(rep, st.contacts)
vel = np.asarray(jax.random.uniform(jax.random.PRNGKey(4), (2000, 3), minval=-1.0, maxval=1.0))
ref = capjax.capturability(com, vel, contacts)
tick("sampled, reference")

# (a) the default: 2 engine chunks of 1,024 (the second 976 states and padding); each device gets 2,
# so the call runs 8 chunks, 6 of them copies of the last state
before = compiled()
res = capjax.label_sharded(com, vel, contacts)
same(res, ref, "default")
assert compiled() == before + 1
assert isinstance(res.margin, np.ndarray) and len(np.unique(res.status)) > 3
tick("(a) default")

# Every state a chunk of its own: one 4-device program (2 states per device per call) for all below.
cfg = capjax.Config(chunk_size=1)
n = 64
sub = lambda tree, idx: jax.tree_util.tree_map(lambda x: x[idx], tree)
ref1 = capjax.capturability(com[:n], vel[:n], sub(contacts, slice(n)), config=cfg)
tick("reference, chunks of 1")
before = compiled()
# (b) uneven batches: fewer states than devices, and not a multiple of them
for m in (2, 5, 13):
  same(capjax.label_sharded(com[:m], vel[:m], sub(contacts, slice(m)), config=cfg, chunk_size=2),
       sub(ref1, slice(m)), f"{m} states")
  tick(f"(b) {m} states")
# one state is one engine chunk: it runs on one device, as capturability itself
same(capjax.label_sharded(com[:1], vel[:1], sub(contacts, slice(1)), config=cfg, chunk_size=2),
     capjax.capturability(com[:1], vel[:1], sub(contacts, slice(1)), config=cfg), "1 state")
# (c) the order is kept
perm = np.random.default_rng(0).permutation(n)
same(capjax.label_sharded(com[perm], vel[perm], sub(contacts, perm), config=cfg, chunk_size=2), sub(ref1, perm),
     "permuted")
# (d) chunks: 8 calls of 4 devices x 2 states
bar = Progress(n, stream=io.StringIO())
same(capjax.label_sharded(com[:n], vel[:n], sub(contacts, slice(n)), config=cfg, chunk_size=2, progress=bar),
     ref1, "chunked")
assert bar.done == n
# broadcasting and leading dims: one CoM and one stance (the first 8 states share them), (2, 4) velocities
one = sub(contacts, 0)
res = capjax.label_sharded(com[0], vel[:8].reshape(2, 4, 3), one, config=cfg, chunk_size=2)
same(res, jax.tree_util.tree_map(lambda x: x[:8].reshape((2, 4) + x.shape[1:]), ref1), "broadcast")
assert compiled() == before + 1, "one program for every batch above"
tick("(b)-(d), broadcasting")
try:
  capjax.label_sharded(com, vel, contacts, mesh=jax.make_mesh((2, 2), ("a", "b")))
  raise AssertionError("a 2-axis mesh was accepted")
except ValueError as e:
  assert "one axis" in str(e)
print("ok")
"""

_ROLLOUT = r"""
import sys
from capjax.mjx import experiment
experiment.pin_to_one_cpu(int(sys.argv[1]))
""" + _COMMON + r"""
from capjax.mjx import rollout, scenes

# 5 pushes x 4 steps of the flat scene, recorded every 2 steps: 10 states, as in tests/test_mjx.py.
model = scenes.load_scene("flat")
basis = rollout.push_basis(model)
qvel0 = rollout.sample_pushes(jax.random.PRNGKey(0), basis, 5, 1.5)
traj = rollout.make_rollout(model, 4, record_every=2)(qvel0)
assert traj.slide.shape == (5, 2)
tick("rollout")
# Engine chunks of 2 states: the 10 states are 5 of them, spread over the 4 devices.
cfg = capjax.Config(chunk_size=2)
before = compiled()
ref = rollout.label_rollout(traj, config=cfg)
same(sharding.label_rollout_sharded(traj, config=cfg), ref, "all")
assert compiled() == before + 1
tick("labels")
# The baselines at the push only, on the same 10 states as 10 one-record rollouts (so the support
# polygon's compilation above serves), the engine's result given.
col = lambda x: np.asarray(x).reshape((10, 1) + np.shape(x)[2:])
one = rollout.Trajectory(time=np.asarray(traj.time)[:1], state=jax.tree_util.tree_map(col, traj.state),
                         n_dropped=col(traj.n_dropped), base_height=col(traj.base_height), slide=col(traj.slide),
                         speed=col(traj.speed))
result = jax.tree_util.tree_map(col, ref.result)
same(sharding.label_rollout_sharded(one, baselines="push", result=result),
     rollout.label_rollout(one, baselines="push", result=result), "push")
tick("baselines at the push")
print("ok")
"""


def _env():
  env = dict(os.environ)
  env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
  env["JAX_PLATFORMS"] = "cpu"
  return env


def _start(code, *args):
  return subprocess.Popen([sys.executable, "-c", code, *map(str, args)], env=_env(), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True)


@pytest.fixture(scope="module")
def workers():
  """The two 4-device processes, started at once; each test waits for its own."""
  cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
  procs = {"core": _start(_CORE), "rollout": _start(_ROLLOUT, cpus[-1])}
  yield procs
  for p in procs.values():
    if p.poll() is None:
      p.kill()
      p.communicate()


def _wait(p, timeout=420):
  try:
    out, _ = p.communicate(timeout=timeout)
  except subprocess.TimeoutExpired:
    p.kill()
    out, _ = p.communicate()
  assert p.returncode == 0 and out.rstrip().endswith("ok"), out[-6000:]


def _same(a, b):
  la, ta = jax.tree_util.tree_flatten(a)
  lb, tb = jax.tree_util.tree_flatten(b)
  assert ta == tb
  for x, y in zip(la, lb):
    x, y = np.asarray(x), np.asarray(y)
    assert x.dtype == y.dtype and x.shape == y.shape
    np.testing.assert_array_equal(x, y)


def _feet_states(n=40):
  feet = capjax.concat_contacts(
      capjax.rectangle_contacts(np.array([0.0, 0.1, 0.0]), np.eye(3), 0.1, 0.07, mu=0.5),
      capjax.rectangle_contacts(np.array([0.0, -0.1, 0.0]), np.eye(3), 0.1, 0.07, mu=0.5))
  rng = np.random.default_rng(0)
  contacts = jax.tree_util.tree_map(lambda x: np.broadcast_to(np.asarray(x), (n,) + x.shape), feet)
  return capjax.CentroidalState(com=np.array([0.0, 0.0, 0.9]) + rng.uniform(-0.1, 0.1, (n, 3)),
                                com_vel=rng.uniform(-1.0, 1.0, (n, 3)), mass=np.full(n, 60.0), contacts=contacts)


def test_one_device_equals_capturability(workers):
  """The single default device (a mesh of 1): capturability's results, compilation and errors."""
  state = _feet_states()
  ref = capjax.capturability(state)
  compiled = _capturability_flat._cache_size()
  mesh = jax.make_mesh((1,), ("batch",), devices=jax.devices()[:1])
  res = capjax.label_sharded(state, mesh=mesh)
  assert isinstance(res, capjax.Result) and isinstance(res.margin, np.ndarray)
  _same(res, ref)
  assert _capturability_flat._cache_size() == compiled, "one device: capturability's own compilation"
  _same(capjax.label_sharded(state.com, state.com_vel, state.contacts, state.mass, mesh=mesh), ref)
  # the same checks, the same messages
  bad = [dict(mass=-np.ones(40)), dict(com_vel=np.zeros((40, 2))), dict(com=np.zeros((7, 3)))]
  for change in bad:
    args = {**dict(com=state.com, com_vel=state.com_vel, contacts=state.contacts, mass=state.mass), **change}
    with pytest.raises(ValueError) as want:
      capjax.capturability(**args)
    with pytest.raises(ValueError) as got:
      capjax.label_sharded(**args, mesh=mesh)
    assert str(got.value) == str(want.value)
  for call in (capjax.capturability, capjax.label_sharded):
    with pytest.raises(TypeError, match="needs com, com_vel and contacts"):
      call(state.com)
  with pytest.raises(ValueError, match="chunk_size"):
    capjax.label_sharded(state, chunk_size=0)


def test_sharded_equals_one_device(workers):
  """(4 devices) defaults, uneven batches, order, chunks, broadcasting: bitwise capturability."""
  _wait(workers["core"])


def test_rollout_sharded_equals_one_device(workers):
  """(4 devices) an MJX rollout labelled sharded: label_rollout's labels, bitwise."""
  _wait(workers["rollout"])
