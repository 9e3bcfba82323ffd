"""Quick accelerator timing: states/s of capjax.capturability on tiled random stances.

    python scripts/gpu_quick.py [sizes...] [--compact K ...] [--kernel B ...] [--dtypes ...]

``--compact`` times each ``capjax.Config(compact=K)`` (0: off, "auto": the
default) at every size and dtype, then ``--kernel`` each
``Config(kernel_block=B)`` (the loops as Pallas kernels of ``B`` states per
instance), and compares each one's statuses, labels and margins with the
first configuration's (bitwise, and the fraction that agree).

  python scripts/gpu_quick.py 1000000 --compact 0 4 8
  python scripts/gpu_quick.py 1000000 --kernel 2 4 8 --dtypes float32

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
  p.add_argument("--kernel", nargs="*", type=int, default=[], help="Config.kernel_block values to time after them")
  p.add_argument("--warps", nargs="+", type=int, default=[1], help="Config.kernel_warps values (with --kernel)")
  p.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
  p.add_argument("--contacts", type=int, default=2, help="contacts per stance (4 corner points each)")
  args = p.parse_args()
  configs = [(f"compact={k}", capjax.Config(compact=None if k == "auto" else int(k))) for k in args.compact]
  # (compact=auto is the default Config: on a GPU its float32 loops are kernels, Config.kernel_block = None.)
  configs += [(f"kernel_block={b} warps={w}", capjax.Config(kernel_block=b, kernel_warps=w))
              for b in args.kernel for w in args.warps]
  print(f"device: {jax.devices()[0].device_kind}", flush=True)
  pool = scenarios.random_multi_contact(jax.random.PRNGKey(0), 2000, args.contacts)
  for dtype in args.dtypes:
    for n in args.sizes:
      com, vel, ct, _ = tiled(pool, n, dtype)
      first_result = None
      for name, config in configs:
        fn = jax.jit(lambda com, vel, ct: capjax.capturability(com, vel, ct, config=config))
        t = time.perf_counter()
        r = jax.block_until_ready(fn(com, vel, ct))
        first = time.perf_counter() - t
        best = 1e9
        for _ in range(3):
          t = time.perf_counter()
          jax.block_until_ready(fn(com, vel, ct))
          best = min(best, time.perf_counter() - t)
        status, margin, label = np.asarray(r.status), np.asarray(r.margin), np.asarray(r.capturable)
        first_result = first_result or (status, margin, label)
        s0, m0, l0 = first_result
        same = np.array_equal(status, s0) and np.array_equal(margin, m0)
        dm = np.max(np.abs(margin - m0) / (1 + np.abs(m0)))
        print(f"{jnp.dtype(dtype).name} K={args.contacts} n={n} {name}: first call {first:.1f} s, "
              f"warm {best * 1e3:.1f} ms, "
              f"{n / best:,.0f} states/s, statuses {np.bincount(status, minlength=14).tolist()}, "
              f"against {configs[0][0]}: bitwise {same}, statuses {np.mean(status == s0):.6f}, "
              f"labels {np.mean(label == l0):.6f}, margins max |d|/(1+|m|) {dm:.2e}", flush=True)


if __name__ == "__main__":
  main()
