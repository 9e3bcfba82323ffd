"""Quick accelerator timing: states/s of capjax.capturability on tiled random stances.

    python scripts/gpu_quick.py [sizes...]
"""

import sys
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
  sizes = [int(s) for s in sys.argv[1:]] or [100_000, 1_000_000]
  print(f"device: {jax.devices()[0].device_kind}", flush=True)
  pool = scenarios.random_multi_contact(jax.random.PRNGKey(0), 2000, 2)
  for dtype in (jnp.float32, jnp.float64):
    for n in sizes:
      com, vel, ct, _ = tiled(pool, n, dtype)
      t = time.perf_counter()
      r = jax.block_until_ready(capjax.capturability(com, vel, ct))
      first = time.perf_counter() - t
      best = 1e9
      for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(capjax.capturability(com, vel, ct))
        best = min(best, time.perf_counter() - t)
      print(f"{jnp.dtype(dtype).name} n={n}: first call {first:.1f} s, warm {best * 1e3:.1f} ms, "
            f"{n / best:,.0f} states/s, statuses {np.bincount(np.asarray(r.status), minlength=14).tolist()}", flush=True)


if __name__ == "__main__":
  main()
