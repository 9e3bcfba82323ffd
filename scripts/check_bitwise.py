#!/usr/bin/env python
"""Bitwise check of the engine: every leaf of ``capjax.capturability``'s Result (and derivatives) against a saved run.

A refactor of the engine must not change one bit of its outputs. This script
judges a fixed batch of each setting of the paper (2 coplanar contacts, 2, 3 and
4 non-coplanar; 256 states each: the outside test data's 100 cases, which hold
every branch of Fig. 3, and 156 random stances, some pushed, some degenerate)
in float64 and float32, with a few execution variants (tail compaction, small
chunks, the Pallas loop kernels in interpret mode, a flywheel), plus
``jax.grad`` of the margin and a ``jax.jvp`` of every float leaf with respect
to ``com`` and ``com_vel`` on a subset. ``--save`` writes the inputs and all
outputs; ``--compare`` reads the inputs back from that file, runs again and
reports every array that differs in any bit (``np.array_equal``, NaN equal to
NaN). Run it in the shipped configuration (no ``XLA_FLAGS``, no
``CAPJAX_CPU_FLAGS``).

  python scripts/check_bitwise.py --save out/bitwise_before.npz
  python scripts/check_bitwise.py --compare out/bitwise_before.npz
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import capjax  # noqa: E402
from capjax import scenarios  # noqa: E402

TESTDATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "capturability_cases.npz"
SETTINGS = {"s2c": (2, True), "s2": (2, False), "s3": (3, False), "s4": (4, False)}
N_CASES, N_RANDOM, N_GRAD = 100, 156, 64
FIELDS = [f.name for f in dataclasses.fields(capjax.Result)]


def make_inputs() -> dict:
  """The fixed batches: ``{setting/name: array}`` (float64, mask bool)."""
  data = dict(np.load(TESTDATA))
  out = {}
  for s, (n_contacts, coplanar) in SETTINGS.items():
    d = {k[len(s) + 1:]: v[:N_CASES] for k, v in data.items() if k.startswith(s + "_")}
    st = scenarios.random_multi_contact(jax.random.PRNGKey(4700 + n_contacts + 10 * coplanar), N_RANDOM, n_contacts,
                                        coplanar=coplanar)
    k = st.contacts.points.shape[-2]
    com = np.concatenate([d["com"], np.asarray(st.com)])
    vel = np.concatenate([d["com_vel"], np.asarray(st.com_vel)])
    points = np.concatenate([d["points"], np.asarray(st.contacts.points)])
    normals = np.concatenate([d["normals"], np.asarray(st.contacts.normals)])
    mu = np.concatenate([np.repeat(d["mu"][:, None], k, 1), np.asarray(st.contacts.mu)])
    mask = np.ones(mu.shape, bool)
    mass = np.concatenate([d["mass"], np.asarray(st.mass)])
    r = N_CASES
    vel[r + 10:r + 40] *= 3.0  # pushed
    vel[r + 40:r + 50] *= 0.05  # slow
    vel[r + 50:r + 53] = 0.0  # zero velocity
    vel[r + 53] = 1e-12  # below zero_velocity_tol
    mask[r + 54] = False  # no active contact (airborne)
    mask[r + 55, : k // 2] = False  # half the contacts off
    com[r + 56, 0] = np.nan  # invalid inputs
    vel[r + 57, 1] = np.inf
    mu[r + 58, 0] = 0.0
    mask[r + 59] = False
    mask[r + 59, 0] = True  # a single point
    # Started off the static region, moving towards it (C3.2.1, C3.2.2 and C3.1 from outside).
    u = vel[r + 60:r + 100] / np.linalg.norm(vel[r + 60:r + 100], axis=1, keepdims=True)
    com[r + 60:r + 100] -= np.linspace(0.05, 0.6, 40)[:, None] * u
    for name, x in dict(com=com, com_vel=vel, points=points, normals=normals, mu=mu, mask=mask, mass=mass).items():
      out[f"{s}/{name}"] = x
  return out


def _execution(**kw):
  """Execution settings: ``capjax.Execution`` where it exists, else the ``Config`` fields of the same names."""
  if hasattr(capjax, "Execution"):
    return dict(execution=capjax.Execution(**kw))
  return dict(config=capjax.Config(**kw))


def _args(inputs, s, dtype, rows=slice(None)):
  g = lambda name: inputs[f"{s}/{name}"][rows]
  cast = lambda x: jnp.asarray(x, dtype)
  contacts = capjax.Contacts(points=cast(g("points")), normals=cast(g("normals")), mu=cast(g("mu")),
                             mask=jnp.asarray(g("mask")))
  return cast(g("com")), cast(g("com_vel")), contacts, cast(g("mass"))


def run(inputs: dict) -> dict:
  out = {}

  def result(tag, res):
    for name, leaf in zip(FIELDS, jax.tree_util.tree_leaves(res)):
      out[f"{tag}/{name}"] = np.asarray(leaf)

  # Derivatives (on a subset) where they cost the fewest compilations: a jvp of every float leaf in float64 for
  # each K and in float32 for one, and a grad of the margin for one K in each dtype.
  jvps = {("s2c", "float64"), ("s3", "float64"), ("s4", "float64"), ("s2", "float32")}
  grads = {("s4", "float64"), ("s3", "float32")}
  for s in SETTINGS:
    for dtype in (jnp.float64, jnp.float32):
      t = time.perf_counter()
      com, vel, contacts, mass = _args(inputs, s, dtype)
      tag = f"{s}/{jnp.dtype(dtype).name}"
      result(f"{tag}/default", capjax.capturability(com, vel, contacts, mass))
      c, v, ct, m = _args(inputs, s, dtype, slice(None, None, 256 // N_GRAD))
      f = lambda c, v: capjax.capturability(c, v, ct, m)
      if (s, jnp.dtype(dtype).name) in grads:
        gc, gv = jax.grad(lambda c, v: jnp.sum(f(c, v).margin), argnums=(0, 1))(c, v)
        out[f"{tag}/grad_com"], out[f"{tag}/grad_com_vel"] = np.asarray(gc), np.asarray(gv)
      if (s, jnp.dtype(dtype).name) in jvps:
        rng = np.random.default_rng(47)
        tc, tv = (jnp.asarray(rng.normal(size=x.shape), dtype) for x in (c, v))
        floats = lambda c, v: [x for x in jax.tree_util.tree_leaves(f(c, v)) if jnp.issubdtype(x.dtype, jnp.floating)]
        _, tangents = jax.jvp(floats, (c, v), (tc, tv))
        for i, x in enumerate(tangents):
          out[f"{tag}/jvp{i}"] = np.asarray(x)
      print(f"{tag}: {time.perf_counter() - t:.1f} s", flush=True)
  # Execution variants (the answer must not change with them) and a flywheel.
  t = time.perf_counter()
  com, vel, contacts, mass = _args(inputs, "s3", jnp.float64)
  result("s3/float64/compact", capjax.capturability(com, vel, contacts, mass,
                                                    **_execution(compact=4, compact_levels=2)))
  com, vel, contacts, mass = _args(inputs, "s4", jnp.float32)
  result("s4/float32/chunk64", capjax.capturability(com, vel, contacts, mass, **_execution(chunk_size=64)))
  com, vel, contacts, mass = _args(inputs, "s2", jnp.float64)
  fw = capjax.Config(angular_momentum_rate_max=20.0)
  result("s2/float64/flywheel", capjax.capturability(com, vel, contacts, mass, config=fw))
  gc, gv = jax.grad(lambda c, v: jnp.sum(capjax.capturability(c, v, contacts, mass, config=fw).margin),
                    argnums=(0, 1))(com, vel)
  out["s2/float64/flywheel/grad_com"], out["s2/float64/flywheel/grad_com_vel"] = np.asarray(gc), np.asarray(gv)
  print(f"variants: {time.perf_counter() - t:.1f} s", flush=True)
  t = time.perf_counter()
  for dtype, block in ((jnp.float64, 2), (jnp.float32, 1)):
    com, vel, contacts, mass = _args(inputs, "s2c", dtype, slice(None, None, 6))
    result(f"s2c/{jnp.dtype(dtype).name}/kernel{block}",
           capjax.capturability(com, vel, contacts, mass, **_execution(kernel_block=block)))
  print(f"kernels: {time.perf_counter() - t:.1f} s", flush=True)
  return out


def _same(a, b) -> bool:
  """Every bit equal (so 0.0 differs from -0.0), except that any NaN equals any NaN."""
  if a.shape != b.shape or a.dtype != b.dtype:
    return False
  if a.dtype.kind != "f":
    return np.array_equal(a, b)
  bits = lambda x: x.view(f"u{x.itemsize}")
  return bool(np.all((bits(a) == bits(b)) | (np.isnan(a) & np.isnan(b))))


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  g = ap.add_mutually_exclusive_group(required=True)
  g.add_argument("--save", type=Path, help="write inputs and outputs here (.npz)")
  g.add_argument("--compare", type=Path, help="compare against this file (written by --save)")
  args = ap.parse_args(argv)
  t0 = time.perf_counter()
  if args.save:
    inputs = make_inputs()
    print(f"inputs: {time.perf_counter() - t0:.1f} s", flush=True)
  else:
    saved = dict(np.load(args.compare))
    inputs = {k[3:]: v for k, v in saved.items() if k.startswith("in/")}
  out = run(inputs)
  if args.save:
    args.save.parent.mkdir(parents=True, exist_ok=True)
    np.savez(args.save, **{f"in/{k}": v for k, v in inputs.items()}, **{f"out/{k}": v for k, v in out.items()})
    print(f"saved {len(out)} arrays ({sum(v.size for v in out.values()):,} values) to {args.save}")
    for s in SETTINGS:
      st = out[f"{s}/float64/default/status"]
      print(s, dict(zip(*(x.tolist() for x in np.unique(st, return_counts=True)))))
    return 0
  want = {k[4:]: v for k, v in saved.items() if k.startswith("out/")}
  missing = sorted(set(want) ^ set(out))
  diff = [k for k in sorted(set(want) & set(out)) if not _same(want[k], out[k])]
  for k in missing:
    print(f"MISSING in one run: {k}")
  for k in diff:
    a, b = want[k], out[k]
    if a.shape != b.shape or a.dtype != b.dtype:
      print(f"DIFFERS {k}: {a.shape} {a.dtype} -> {b.shape} {b.dtype}")
      continue
    bad = ~((a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else (a == b))
    bad = bad.reshape(bad.shape[0], -1).any(axis=1) if bad.ndim > 1 else bad
    idx = np.flatnonzero(bad)
    print(f"DIFFERS {k}: {idx.size} of {bad.size} states, e.g. index {idx[:8].tolist()}: "
          f"{a.reshape(a.shape[0], -1)[idx[:4]].tolist()} -> {b.reshape(b.shape[0], -1)[idx[:4]].tolist()}")
  n = len(set(want) & set(out))
  print(f"compared {n} arrays ({sum(want[k].size for k in set(want) & set(out)):,} values): "
        f"{'all bitwise identical' if not diff and not missing else f'{len(diff)} differ, {len(missing)} missing'}"
        f" ({time.perf_counter() - t0:.0f} s)")
  return 1 if diff or missing else 0


if __name__ == "__main__":
  sys.exit(main())
