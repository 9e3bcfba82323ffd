"""Accelerator costs of the baselines and of labelling MJX states, beside ``mjx.step``.

    python scripts/gpu_costs.py [--batches 4096 32768] [--baseline-sizes 100000] [--no-mjx]

Prints, for the default device: states/s of the two capture-point margins and
of the robustness LP on random stances (float32 and float64), and for the
built-in humanoid's flat scene at each batch: the time of one vmapped
``mjx.step``, of one labelling (``capjax.mjx.centroidal_state`` +
``capjax.capturability``) of the same batch of states, and their ratio. Every
timing is the best of 5 warm calls, each blocked with ``jax.block_until_ready``.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import capjax  # noqa: E402
from gpu_quick import tiled  # noqa: E402  (scripts/ is on sys.path when run as a script)


def best_of(fn, n=5):
  jax.block_until_ready(fn())  # compile
  t = []
  for _ in range(n):
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    t.append(time.perf_counter() - t0)
  return min(t)


def baselines(sizes):
  pool = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(0), 2000, 2)
  for dtype in (jnp.float32, jnp.float64):
    for n in sizes:
      com, vel, ct, mass = tiled(pool, n, dtype)
      # Inputs are arguments, not closed-over constants (XLA would fold those at compile time).
      args = (com, vel, ct, mass)
      fns = {
          "capturability": lambda com, vel, ct, mass: capjax.capturability(com, vel, ct).margin,
          "cp_convex_hull": lambda com, vel, ct, mass: capjax.capture_point_margin(com, vel, ct, "convex_hull"),
          "cp_support_polygon": lambda com, vel, ct, mass: capjax.capture_point_margin(com, vel, ct,
                                                                                      "support_polygon"),
          "robustness": lambda com, vel, ct, mass: capjax.static_equilibrium_robustness(com, ct, mass),
      }
      for name, fn in fns.items():
        jitted = jax.jit(fn)
        s = best_of(lambda: jitted(*args), 3)
        print(f"{jnp.dtype(dtype).name} {name:>19} n={n}: {s * 1e3:9.1f} ms, {n / s:14,.0f} states/s", flush=True)


def mjx_costs(batches, dtype):
  import mujoco
  from mujoco import mjx

  from capjax.mjx import centroidal_state, load_scene

  m = load_scene("flat")
  d = mujoco.MjData(m)
  mujoco.mj_resetDataKeyframe(m, d, 0)
  mujoco.mj_forward(m, d)
  mx = mjx.put_model(m)
  dx = mjx.put_data(m, d)
  cast = lambda t: jax.tree_util.tree_map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x,
                                          t)
  mx, dx = cast(mx), cast(dx)
  step = jax.jit(jax.vmap(lambda d: mjx.step(mx, d)))
  label = jax.jit(lambda d: capjax.capturability(centroidal_state(mx, d)).margin)
  for b in batches:
    qvel = dx.qvel + 0.05 * jax.random.normal(jax.random.PRNGKey(b), (b, m.nv), dtype)
    batch = jax.vmap(lambda v: dx.replace(qvel=v))(qvel)
    batch = jax.block_until_ready(step(batch))  # contacts and velocities of a real step
    t_step = best_of(lambda: step(batch))
    t_label = best_of(lambda: label(batch))
    print(f"mjx {jnp.dtype(dtype).name} flat batch {b}: mjx.step {t_step * 1e3:.2f} ms ({b / t_step:,.0f} steps/s), "
          f"label {t_label * 1e3:.2f} ms ({b / t_label:,.0f} states/s), label / step = {t_label / t_step:.2f}",
          flush=True)


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--batches", type=int, nargs="+", default=[4096, 32768])
  p.add_argument("--baseline-sizes", type=int, nargs="+", default=[100_000])
  p.add_argument("--no-mjx", action="store_true")
  args = p.parse_args()
  print(f"device: {jax.devices()[0].device_kind}, backend {jax.default_backend()}", flush=True)
  baselines(args.baseline_sizes)
  if not args.no_mjx:
    for dtype in (jnp.float32, jnp.float64):
      mjx_costs(args.batches, dtype)


if __name__ == "__main__":
  main()
