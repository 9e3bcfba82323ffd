"""Device memory of one capjax.capturability program, per state, from XLA's buffer assignment.

    python scripts/memory.py [--sizes N ...] [--contacts C ...] [--dtypes float32 float64] [--chunk M] [--run]

For every (batch ``N``, ``C`` contacts of 4 points, dtype) it compiles
``capjax.capturability`` on shapes only (``jit(...).lower(...).compile()``,
nothing is allocated) and prints the compiled program's
``memory_analysis()``: its arguments (the states), outputs (the ``Result``)
and temporaries (the tableaux and bases of the states in flight), in total
and per state (issue 7 asks that 1e6 states fit in 8 GB).

``--chunk`` sets ``Config(chunk_size=M)`` (``batch``: one chunk, the worst
case for memory); by default it is the chunk an accelerator's
``Config().chunk(dtype, K)`` gives, so the program is the one a GPU runs
(whatever the machine). On a CPU the numbers are the CPU compiler's buffer
assignment of that program, a close guide to, not a measurement of, a GPU's.

``--grad`` reads the program of ``jax.grad`` of the margins' sum in the CoM
instead (a derivative keeps each walk's recorded bases, ``Config.max_pieces``).

``--run`` also runs each program on tiled random stances: it prints the best
of two warm runs' wall time and, where the device reports it (GPUs do, CPUs do
not), the device's peak bytes in use (``Device.memory_stats()["peak_bytes_in_use"]``;
the peak of the process so far, so run the sizes in increasing order).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import capjax  # noqa: E402
from capjax import scenarios  # noqa: E402


def _args(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--sizes", type=int, nargs="+", default=[4096, 65536])
  p.add_argument("--contacts", type=int, nargs="+", default=[2], help="contact surfaces of 4 points (K = 4 C)")
  p.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
  p.add_argument("--chunk", default="gpu",
                 help="Config.chunk_size, 'batch' (one chunk) or 'gpu' (default: what Config().chunk gives on a GPU)")
  p.add_argument("--flywheel", type=float, default=0.0,
                 help="Config.angular_momentum_rate_max [N m] (default 0: no flywheel; > 0 adds 8 columns and a row)")
  p.add_argument("--max-pieces", type=int, default=capjax.Config().max_pieces, help="Config.max_pieces")
  p.add_argument("--grad", action="store_true",
                 help="the program of jax.grad of the margins' sum in the CoM instead (it keeps the recorded bases)")
  p.add_argument("--run", action="store_true",
                 help="also run each program: its warm wall time and the device's peak memory")
  return p.parse_args(argv)


def _states(n: int, contacts: int, dtype):
  """``n`` random stances of ``contacts`` surfaces, tiled from a pool of 2,000, on the default device."""
  pool = scenarios.random_multi_contact(jax.random.PRNGKey(0), 2000, contacts)
  idx = np.arange(n) % pool.com.shape[0]
  take = lambda x: jnp.asarray(np.asarray(x)[idx], bool if x.dtype == bool else dtype)
  c = pool.contacts
  return (take(pool.com), take(pool.com_vel),
          capjax.Contacts(points=take(c.points), normals=take(c.normals), mu=take(c.mu), mask=take(c.mask)))


def _peak() -> float | None:
  stats = jax.devices()[0].memory_stats()
  return None if not stats or "peak_bytes_in_use" not in stats else float(stats["peak_bytes_in_use"])


def main(argv=None) -> int:
  args = _args(argv)
  dev = jax.devices()[0]
  print(f"device: {dev.device_kind} ({jax.default_backend()}), jax {jax.__version__}", flush=True)
  mb = lambda x: f"{x / 1e6:,.1f}"
  print(f"\nflywheel: angular_momentum_rate_max = {args.flywheel} N m; max_pieces = {args.max_pieces}; "
        f"program: {'jax.grad of the margins in the CoM' if args.grad else 'forward'}")
  print("\n| batch | K | dtype | chunk | arguments [MB] | outputs [MB] | temporaries [MB] | total [GB] "
        "| total per state [B] | compile [s] | warm run [ms] | device peak [MB] |")
  print("| ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |", flush=True)
  for dtype in args.dtypes:
    dt = jnp.dtype(dtype)
    for contacts in args.contacts:
      k = 4 * contacts
      for n in args.sizes:
        config = capjax.Config(angular_momentum_rate_max=args.flywheel, max_pieces=args.max_pieces)
        chunk = {"batch": n, "gpu": config.chunk(dt, k, backend="gpu")}.get(args.chunk) or int(args.chunk)
        config = dataclasses.replace(config, chunk_size=chunk)
        fn = jax.jit(lambda com, vel, c, mass: capjax.capturability(com, vel, c, mass, config=config))
        if args.grad:
          fn = jax.jit(jax.grad(lambda com, vel, c, mass: capjax.capturability(com, vel, c, mass,
                                                                              config=config).margin.sum()))
        s = lambda *shape, d=dt: jax.ShapeDtypeStruct(shape, d)
        shapes = (s(n, 3), s(n, 3), capjax.Contacts(points=s(n, k, 3), normals=s(n, k, 3), mu=s(n, k),
                                                    mask=s(n, k, d=jnp.dtype(bool))), s(n))
        t = time.perf_counter()
        compiled = fn.lower(*shapes).compile()
        seconds = time.perf_counter() - t
        m = compiled.memory_analysis()
        total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
        peak = run = "n/a"
        if args.run:
          inputs = (*_states(n, contacts, dt), jnp.full(n, 60.0, dt))
          jax.block_until_ready(compiled(*inputs))
          p = _peak()
          peak = "n/a" if p is None else mb(p)
          runs = []
          for _ in range(2):
            t = time.perf_counter()
            jax.block_until_ready(compiled(*inputs))
            runs.append(time.perf_counter() - t)
          run = f"{min(runs) * 1e3:,.1f}"
        print(f"| {n:,} | {k} | {dt.name} | {config.chunk():,} | {mb(m.argument_size_in_bytes)} | "
              f"{mb(m.output_size_in_bytes)} | {mb(m.temp_size_in_bytes)} | {total / 1e9:.2f} | {total / n:,.0f} | "
              f"{seconds:.1f} | {run} | {peak} |", flush=True)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
