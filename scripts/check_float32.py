"""Float32 against float64 labels on random stances, on whatever device JAX uses.

    python scripts/check_float32.py [--n 2000] [--settings 2c 2 3 4]

Prints, per setting, the label and status agreement of float32 with float64 on
``n`` distinct random states, and the states that hit a loop cap.
"""

import argparse
import collections

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import capjax  # noqa: E402
from capjax import scenarios  # noqa: E402

SETTINGS = {"2c": (2, True), "2": (2, False), "3": (3, False), "4": (4, False)}


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--n", type=int, default=2000)
  p.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
  args = p.parse_args()
  print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()})")
  print(f"{'setting':8} {'n':>6} {'labels':>8} {'statuses':>9} {'max_iter f32/f64':>17}")
  for name in args.settings:
    k, cop = SETTINGS[name]
    st = scenarios.random_multi_contact(jax.random.PRNGKey(7 + k + 10 * cop), args.n, k, coplanar=cop)
    r64 = capjax.capturability(st)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    c = st.contacts
    r32 = capjax.capturability(f32(st.com), f32(st.com_vel),
                               capjax.Contacts(points=f32(c.points), normals=f32(c.normals), mu=f32(c.mu), mask=c.mask))
    lab = np.mean(np.asarray(r32.capturable) == np.asarray(r64.capturable))
    sts = np.mean(np.asarray(r32.status) == np.asarray(r64.status))
    mi = lambda r: int(np.sum(np.asarray(r.status) == capjax.Status.MAX_ITERATIONS))
    print(f"{name:8} {args.n:6d} {lab:8.4f} {sts:9.4f} {mi(r32):>8d}/{mi(r64):<8d}")
    diff = np.asarray(r32.status) != np.asarray(r64.status)
    if diff.any():
      pairs = collections.Counter((capjax.Status(a).name, capjax.Status(b).name)
                                  for a, b in zip(np.asarray(r32.status)[diff], np.asarray(r64.status)[diff]))
      print("   f32 vs f64 status pairs:", dict(pairs))


if __name__ == "__main__":
  main()
