"""What bounds the engine on an accelerator: one warm call under ``Config`` variants that take work away.

    python scripts/gpu_variants.py [N]        # default N = 1,000,000 float32 states of two random feet

Times ``capjax.capturability`` (best of 3 warm calls, first call apart) on
``N`` tiled random two-feet stances (``gpu_quick.tiled``) with the default
``Config`` and with variants that shrink one part of the work: fewer piece
records (``max_pieces``, the walk's largest carried array after the tableau),
one loop iteration (``max_iterations=1``: what is left is the work outside
the loops) and no C3.3 reversals. The variants change results (the share of
statuses equal to the default's is printed), so they measure costs, not
configurations to use.
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import capjax  # noqa: E402
from gpu_quick import tiled  # noqa: E402  (scripts/ is on sys.path when run as a script)

VARIANTS = [("default", capjax.Config()), ("max_pieces=8", capjax.Config(max_pieces=8)),
            ("max_pieces=4", capjax.Config(max_pieces=4)), ("max_iterations=1", capjax.Config(max_iterations=1)),
            ("max_reversals=0", capjax.Config(max_reversals=0))]


def main():
  p = argparse.ArgumentParser()
  p.add_argument("n", type=int, nargs="?", default=1_000_000, help="float32 states (default 1,000,000)")
  n = p.parse_args().n
  print(f"device: {jax.devices()[0].device_kind}", flush=True)
  pool = capjax.scenarios.random_multi_contact(jax.random.PRNGKey(0), 2000, 2)
  com, vel, ct, _ = tiled(pool, n, jnp.float32)
  base = None
  for name, cfg in VARIANTS:
    fn = jax.jit(lambda com, vel, ct, cfg=cfg: capjax.capturability(com, vel, ct, config=cfg))
    t = time.perf_counter()
    r = jax.block_until_ready(fn(com, vel, ct))
    first = time.perf_counter() - t
    ts = []
    for _ in range(3):
      t = time.perf_counter()
      jax.block_until_ready(fn(com, vel, ct))
      ts.append(time.perf_counter() - t)
    st = np.asarray(r.status)
    base = st if base is None else base
    print(f"{name}: first {first:.1f} s, best {min(ts) * 1e3:.1f} ms, {n / min(ts):,.0f} states/s, "
          f"status agree {np.mean(st == base):.4f}, pieces max {int(np.max(np.asarray(r.n_pieces)))}", flush=True)


if __name__ == "__main__":
  main()
