"""Throughput of the balance controller's closed loop (QP + rigid-contact step), per batch size and QP solver.

  python scripts/balance_throughput.py --scene flat --batches 256 --steps 100 --qp-solvers admm active_set

Samples pushed states (``capjax.balance.sampling``), and for each QP solver
(``Settings.qp_solver``) compiles one chunk of ``--steps`` control steps, then
times the next ``--chunks`` chunks on the same trials; prints trial-steps/s,
the mean solver iterations per step and, with several solvers, each one's
speed-up over the first.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _common import machine, qp_stages  # noqa: E402


def main(argv=None):
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--scene", default="flat")
  p.add_argument("--batches", type=int, nargs="+", default=[64])
  p.add_argument("--steps", type=int, default=50)
  p.add_argument("--float32", action="store_true")
  p.add_argument("--qp-solvers", nargs="+", default=["active_set"], choices=["admm", "active_set"],
                 help="QP solvers to time on the same states, one after the other (the first is the baseline)")
  p.add_argument("--chunks", type=int, default=1, help="chunks of --steps timed after the first (compiling) one")
  p.add_argument("--workers", type=int, default=None)
  p.add_argument("--states", type=Path, default=None,
                 help="directory of initial_<scene>.npz to load instead of sampling (its first states)")
  p.add_argument("--qp-threads", type=int, default=None,
                 help="host threads of the active-set solver (default: every core)")
  p.add_argument("--pieces", action="store_true",
                 help="also time the pieces of one step (dynamics terms, QP build, one ADMM block, one polish)")
  p.add_argument("--sub-batches", type=int, nargs="*", default=[],
                 help="with --pieces, also time the solver's pieces on the first k lanes (the size of a late "
                      "QP stage): one ADMM block, its factorization alone, its iterations alone, one polish")
  p.add_argument("--qp-stages", type=qp_stages, nargs="+", default=None,
                 help="QP stage plans (e.g. 0:1,500:0.25 0:1,50:0.25,450:0.04): the trials run the first; "
                      "--pieces times one whole solve of each on the same QPs (default: Settings().qp_stages)")
  args = p.parse_args(argv)
  import jax
  if not args.float32:
    jax.config.update("jax_enable_x64", True)
  import jax.numpy as jnp
  from mujoco import mjx

  from capjax.balance import experiment as ex
  from capjax.balance import sampling
  from capjax.balance import simulate as sim
  from capjax.balance.controller import VARIANTS
  from capjax.mjx.scenes import load_scene

  print(machine(), flush=True)
  model = load_scene(args.scene)
  robot = ex.robot_for(model, args.scene)
  t0 = time.perf_counter()
  path = args.states / f"initial_{args.scene}.npz" if args.states else None
  if path and path.exists():
    states = sampling.take_states(sampling.load_initial_states(path), slice(0, max(args.batches)))
  else:
    states = sampling.sample_initial_states(args.scene, max(args.batches), seed=0, workers=args.workers)
  print(f"{states.qpos.shape[0]} states ({path or 'sampled'}) in {time.perf_counter() - t0:.1f} s", flush=True)
  mx = mjx.put_model(model)
  q_dtype = dtype = jnp.float32 if args.float32 else jnp.float64
  plans = args.qp_stages or [sim.Settings().qp_stages]
  params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, q_dtype), VARIANTS[0].params())
  template = mjx.make_data(mx)
  for b in args.batches:
    q = jnp.asarray(states.qpos[:b], dtype)
    v = jnp.asarray(states.qvel[:b], dtype)
    rates = {}
    for solver in args.qp_solvers:
      settings = sim.Settings(chunk=args.steps, qp_stages=plans[0], qp_solver=solver,
                              active_set=sim.Settings().active_set._replace(threads=args.qp_threads))
      advance = sim.make_advance(mx, robot, settings)
      trial = jax.jit(lambda q, v: sim.start(mx, template, robot, q, v, settings))(q, v)
      t0 = time.perf_counter()
      trial = jax.block_until_ready(advance(trial, params))
      t_compile = time.perf_counter() - t0
      it0 = np.asarray(trial.qp_iterations).sum()
      steps0 = np.asarray(trial.steps).sum()
      t0 = time.perf_counter()
      for _ in range(args.chunks):
        trial = jax.block_until_ready(advance(trial, params))
      dt = time.perf_counter() - t0
      # Trial-steps actually run: lanes whose trial ended stop counting.
      done = int(np.asarray(trial.steps).sum() - steps0)
      iters = (np.asarray(trial.qp_iterations).sum() - it0) / max(done, 1)
      live = int(np.sum(np.asarray(trial.outcome) == 0))
      rates[solver] = done / dt
      print(f"batch {b}, {solver}: {done / dt:.4g} trial-steps/s ({done} trial-steps in {dt:.2f} s; first chunk "
            f"with compile {t_compile:.1f} s), {iters:.2f} solver iterations/step, {live} of {b} still running; "
            f"outcomes {np.bincount(np.asarray(trial.outcome), minlength=6).tolist()}", flush=True)
      if args.pieces and solver == "admm":
        time_pieces(mx, template, robot, settings, params, trial, plans, args.sub_batches)
    base = args.qp_solvers[0]
    for solver in args.qp_solvers[1:]:
      print(f"batch {b}: {solver} runs {rates[solver] / rates[base]:.1f}x the trial-steps/s of {base}", flush=True)


def _timed(fn, *args, repeat=5):
  import jax
  jax.block_until_ready(fn(*args))
  t0 = time.perf_counter()
  for _ in range(repeat):
    jax.block_until_ready(fn(*args))
  return (time.perf_counter() - t0) / repeat


def time_pieces(mx, template, robot, settings, params, trial, plans, sub_batches=()):
  """Milliseconds per call, at the trial batch, of each piece of one control step (the whole solve per plan)."""
  import jax
  import jax.numpy as jnp

  from capjax.balance import controller as ctl
  from capjax.balance import qp as qp_lib

  terms_fn = jax.jit(jax.vmap(lambda q, v: ctl.dynamics_terms(mx, template, robot, q, v)))
  build = jax.jit(jax.vmap(lambda tm, q, v, r: ctl.balance_qp(tm, q, v, r, robot, params, settings.gains, settings.dt)))
  terms = terms_fn(trial.qpos, trial.qvel)
  P, q, A, l, u = build(terms, trial.qpos, trial.qvel, trial.ref)
  s = settings.qp
  # One ADMM block (check_every iterations, no polish) and the whole solve as the trials run it.
  block = qp_lib.QPSettings(max_steps=s.check_every, check_every=s.check_every, eps_abs=0.0, eps_rel=0.0,
                            polish=False)
  solve = lambda st: jax.jit(jax.vmap(lambda P, q, A, l, u, w: qp_lib.solve_qp(P, q, A, l, u, settings=st, init=w)))
  polish_only = qp_lib.QPSettings(max_steps=0, polish=True, polish_stages=1, eps_abs=1e30, eps_rel=0.0)
  whole = lambda plan: jax.jit(lambda P, q, A, l, u, w: qp_lib.solve_qp_batch(P, q, A, l, u, settings=s, init=w,
                                                                                stages=plan))
  b = trial.qpos.shape[0]
  out = {"dynamics terms": _timed(terms_fn, trial.qpos, trial.qvel),
         "QP build": _timed(build, terms, trial.qpos, trial.qvel, trial.ref),
         f"ADMM block ({s.check_every} iterations)": _timed(solve(block), P, q, A, l, u, trial.warm),
         "polish": _timed(solve(polish_only), P, q, A, l, u, trial.warm)}
  print(f"  pieces at batch {b}: " + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in out.items()), flush=True)
  for k in sub_batches:
    time_sub_batch(P[:k], q[:k], A[:k], l[:k], u[:k], jax.tree_util.tree_map(lambda x: x[:k], trial.warm), s)
  for plan in plans:
    fn = whole(plan)
    ms = _timed(fn, P, q, A, l, u, trial.warm) * 1e3
    sol = fn(P, q, A, l, u, trial.warm)
    its = jnp.asarray(sol.iterations)
    stages = ",".join(f"{i}:{f:g}" for i, f in plan)
    print(f"  whole QP solve, stages {stages}: {ms:.2f} ms; iterations mean {float(its.mean()):.1f}, "
          f"max {int(its.max())}, polished {float(jnp.mean(sol.polished)):.3f}, "
          f"status counts {np.bincount(np.asarray(sol.status), minlength=4).tolist()}", flush=True)


def time_sub_batch(P, q, A, l, u, warm, s):
  """Where a late QP stage's time goes: milliseconds per call on a small batch of lanes.

  A late stage runs few lanes for hundreds of iterations, so its cost per
  iteration is latency, not arithmetic; this splits one ADMM block into its
  factorization (Cholesky and the explicit inverse of the KKT matrix) and its
  ``check_every`` matrix-vector iterations, and times one polish beside them.
  """
  import jax
  import jax.numpy as jnp

  from capjax.balance import qp as qp_lib

  n = P.shape[-1]
  eye = jnp.eye(n, dtype=P.dtype)
  K = P + jnp.einsum("bmi,bmj->bij", A, A) + 1e-6 * eye

  @jax.jit
  def factor(K):
    return jax.vmap(lambda K: jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(K), True), eye))(K)

  @jax.jit
  def cholesky(K):
    return jnp.linalg.cholesky(K)

  @jax.jit
  def inverse(K):
    return jnp.linalg.inv(K)

  @jax.jit
  def iterations(K_inv, A, q, l, u, x):
    # The operations of qp.solve_qp's iteration with a fixed rho and alpha: a stand-in for timing only.
    def one(K_inv, A, q, l, u, x):
      def it(_, c):
        x, z, y = c
        x_t = K_inv @ (1e-6 * x - q + A.T @ (0.1 * z - y))
        z_t = A @ x_t
        z_n = jnp.clip(1.6 * z_t - 0.6 * z + y / 0.1, l, u)
        return 1.6 * x_t - 0.6 * x, z_n, y + 0.1 * (1.6 * z_t - 0.6 * z - z_n)
      return jax.lax.fori_loop(0, s.check_every, it, (x, A @ x, jnp.zeros_like(l)))[0]
    return jax.vmap(one)(K_inv, A, q, l, u, x)

  solve = lambda st: jax.jit(jax.vmap(lambda P, q, A, l, u, w: qp_lib.solve_qp(P, q, A, l, u, settings=st, init=w)))
  block = qp_lib.QPSettings(max_steps=s.check_every, check_every=s.check_every, eps_abs=0.0, eps_rel=0.0,
                            polish=False, polish_warm=False)
  polish_only = qp_lib.QPSettings(max_steps=0, polish=True, polish_stages=1, eps_abs=1e30, eps_rel=0.0)
  long = qp_lib.QPSettings(max_steps=450, check_every=s.check_every, eps_abs=0.0, eps_rel=0.0, polish=False,
                           polish_warm=False)
  K_inv = factor(K)
  out = {f"ADMM block ({s.check_every} iterations)": _timed(solve(block), P, q, A, l, u, warm),
         "its factorization (Cholesky + inverse)": _timed(factor, K),
         "Cholesky alone": _timed(cholesky, K),
         "jnp.linalg.inv": _timed(inverse, K),
         f"{s.check_every} iterations alone": _timed(iterations, K_inv, A, q, l, u, warm.x),
         "polish": _timed(solve(polish_only), P, q, A, l, u, warm),
         "450 ADMM iterations (18 blocks)": _timed(solve(long), P, q, A, l, u, warm, repeat=2)}
  print(f"  pieces at sub-batch {P.shape[0]} (n={n}, m={A.shape[1]}): "
        + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in out.items()), flush=True)


if __name__ == "__main__":
  main()
