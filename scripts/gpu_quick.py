"""Quick accelerator timing: states/s of capjax.capturability on tiled random stances.

    python scripts/gpu_quick.py [sizes...] [--compact K ...]

``--compact`` times each ``capjax.Config(compact=K)`` (0: off, "auto": the
default) at every size and dtype, and checks that its statuses and margins
equal the first one's.

  python scripts/gpu_quick.py 1000000 --compact 0 4 8

"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import capjax  # noqa: E402
from capjax import scenarios  # noqa: E402


def tiled(pool, n, dtype):
  """``n`` states tiled from ``pool`` (a batched CentroidalState), floats cast to ``dtype``: (com, vel, contacts, mass)."""
  rep = -(-n // pool.com.shape[0])
  tile = lambda x: jnp.asarray(jnp.concatenate([x] * rep)[:n], x.dtype if x.dtype == bool else dtype)
  c = pool.contacts
  ct = capjax.Contacts(points=tile(c.points), normals=tile(c.normals), mu=tile(c.mu), mask=tile(c.mask))
  return tile(pool.com), tile(pool.com_vel), ct, tile(pool.mass)


def main():
  p = argparse.ArgumentParser()
  p.add_argument("sizes", type=int, nargs="*", default=[100_000, 1_000_000])
  p.add_argument("--compact", nargs="+", default=["auto"], help="Config.compact values to compare (0: off)")
  args = p.parse_args()
  print(f"device: {jax.devices()[0].device_kind}", flush=True)
  pool = scenarios.random_multi_contact(jax.random.PRNGKey(0), 2000, 2)
  for dtype in (jnp.float32, jnp.float64):
    for n in args.sizes:
      com, vel, ct, _ = tiled(pool, n, dtype)
      first_result = None
      for k in args.compact:
        config = capjax.Config(compact=None if k == "auto" else int(k))
        fn = jax.jit(lambda com, vel, ct: capjax.capturability(com, vel, ct, config=config))
        t = time.perf_counter()
        r = jax.block_until_ready(fn(com, vel, ct))
        first = time.perf_counter() - t
        best = 1e9
        for _ in range(3):
          t = time.perf_counter()
          jax.block_until_ready(fn(com, vel, ct))
          best = min(best, time.perf_counter() - t)
        status, margin = np.asarray(r.status), np.asarray(r.margin)
        first_result = first_result or (status, margin)
        same = np.array_equal(status, first_result[0]) and np.array_equal(margin, first_result[1])
        print(f"{jnp.dtype(dtype).name} n={n} compact={k}: first call {first:.1f} s, warm {best * 1e3:.1f} ms, "
              f"{n / best:,.0f} states/s, statuses {np.bincount(status, minlength=14).tolist()}, "
              f"equal to compact={args.compact[0]}: {same}", flush=True)


if __name__ == "__main__":
  main()
