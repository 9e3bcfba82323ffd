"""Random initial states of the built-in humanoid for the push-recovery test (paper Sec. V-B).

The paper starts each simulation from a random configuration ``q`` in contact
and a random velocity ``v`` (as if an impulse had just hit the robot):

* ``q``: every contact in touch on its surface (soles flat), the CoM above the
  support polygon (here: in static equilibrium, the multi-contact
  generalization), no self-collision, joints in their ranges;
* ``v``: zero velocity at every contact point, and every joint able to stop
  before its position bound with the deceleration ``ddq_max`` (eq. 15), within
  its velocity limit.

This module draws such states offline with numpy and MuJoCo's C API (no JAX
except for the final static-equilibrium LP, batched in the calling process):

1. perturb the scene's keyframe 0: joint posture (uniform noise), the contact
   targets on their surfaces (feet shifted and yawed, hands shifted on the wall)
   and a CoM ground-projection target inside the feet's support area;
2. a damped Gauss-Newton IK puts every contact exactly on its target (contacts
   and CoM hard, the posture and an upright pelvis in their null space);
3. reject: IK not converged, joints out of range, a contact off its surface's
   face, self-collision (or the robot's links in the environment), and CoM not
   in static equilibrium (:func:`capjax.static_equilibrium_robustness` <= 0);
4. a random direction in the null space of the stacked contact-point Jacobian,
   scaled by ``u * max_scale`` (``u ~ U(0, 1)``, ``max_scale`` the largest factor
   that satisfies eq. 15 and the velocity limits).

Self-collision: the robot's geoms never collide in the scenes (contype 0), so a copy of
the model gives every robot geom a collision bit of its own and runs MuJoCo's collision
detection on the primitive link geoms (capsules, boxes, spheres): a penetration between
two links more than :data:`SELF_COLLISION_SKIP` joints apart is a self-collision, and one
between a link other than the soles and touching hands and the environment (a knee in
the wall, the free hand in the floor) is rejected too.

Candidates are drawn in fixed-size chunks, each with its own seed
(``SeedSequence([seed, scene index, chunk index])``), over a process pool; the
first ``n`` accepted in chunk order are kept, so the result does not depend on
the number of workers. Command line::

  python -m capjax.balance.sampling --scene flat --n 10000 --seed 0 --out out/initial_flat.npz
  python -m capjax.balance.sampling --scene all --n 10000 --out out/initial_{scene}.npz

The contact model is in :mod:`capjax.balance._contact_model`, one process's
candidate sampler (IK and checks) in :mod:`capjax.balance._sampler`; this
module draws chunks over a process pool, checks static equilibrium, and reads
and writes the states.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import time
from pathlib import Path
from typing import Dict, List, NamedTuple, Optional

import numpy as np

from capjax.balance._contact_model import MU, ContactModel, contact_model
from capjax.balance._sampler import (BASE_VELOCITY_STD, COM_SHRINK, FOOT_SHIFT, FOOT_YAW, GROUP_NOISE, HAND_SHIFT,
                                     IK_RANGE_MARGIN, REASONS, SELF_COLLISION_SKIP, VELOCITY_STD, _OK, _STATIC,
                                     _Sampler)
from capjax.mjx.scenes import SCENES

__all__ = [
    "MU",
    "CHUNK",
    "REASONS",
    "GROUP_NOISE",
    "VELOCITY_STD",
    "BASE_VELOCITY_STD",
    "FOOT_SHIFT",
    "FOOT_YAW",
    "HAND_SHIFT",
    "COM_SHRINK",
    "IK_RANGE_MARGIN",
    "SELF_COLLISION_SKIP",
    "ContactModel",
    "InitialStates",
    "contact_model",
    "sample_initial_states",
    "take_states",
    "save_initial_states",
    "load_initial_states",
]

log = logging.getLogger(__name__)

#: Candidates per chunk (one seed each chunk; fixed so results do not depend on ``workers``).
CHUNK = 16


class InitialStates(NamedTuple):
  """``n`` random initial states of one scene (paper Sec. V-B).

  Attributes:
    qpos: ``(n, nq)`` configurations (free base position [m] and quaternion, then joints [rad]).
    qvel: ``(n, nv)`` velocities (MuJoCo's: base linear in world frame [m/s], base angular in
      the base frame [rad/s], joints [rad/s]); zero at every contact point.
    points: ``(n, K, 3)`` [m] world contact points (:class:`ContactModel` order).
    normals: ``(n, K, 3)`` world contact normals (unit).
    com: ``(n, 3)`` [m] the robot's centre of mass.
    com_vel: ``(n, 3)`` [m/s] its velocity.
    max_scale: ``(n,)`` the largest factor on the sampled direction that eq. (15) and the
      velocity limits allow (directions are normalized so that ``max_j |d_j| / vlim_j = 1``,
      hence ``max_scale <= 1``).
    scale: ``(n,)`` the factor used, ``u * max_scale`` with ``u ~ U(0, 1)``: ``qvel = scale * d``.
    seed: the seed.
    scene: the scene name.
    robustness: ``(n,)`` [N] static-equilibrium robustness of the configuration (> 0).
    attempts: candidates drawn (in chunk order) up to the ``n``-th accepted one.
  """

  qpos: np.ndarray
  qvel: np.ndarray
  points: np.ndarray
  normals: np.ndarray
  com: np.ndarray
  com_vel: np.ndarray
  max_scale: np.ndarray
  scale: np.ndarray
  seed: int
  scene: str
  robustness: Optional[np.ndarray] = None
  attempts: int = 0

  @property
  def acceptance(self) -> float:
    """Accepted / drawn candidates."""
    return len(self.qpos) / self.attempts if self.attempts else float("nan")


_SAMPLERS: Dict[str, _Sampler] = {}


def _sampler(scene: str) -> _Sampler:
  if scene not in _SAMPLERS:
    _SAMPLERS[scene] = _Sampler(scene)
  return _SAMPLERS[scene]


def _chunk(args):
  """Worker: ``(codes (CHUNK,), [state dicts of code 0])`` of chunk ``index``."""
  scene, seed, index, ddq_max, posture_noise = args
  s = _sampler(scene)
  rng = np.random.default_rng(np.random.SeedSequence([seed, SCENES.index(scene), index]))
  codes, states = [], []
  for _ in range(CHUNK):
    code, st = s.candidate(rng, ddq_max, posture_noise)
    codes.append(code)
    if st is not None:
      states.append(st)
  return np.array(codes), states


def _robustness(com, points, normals, mass) -> np.ndarray:
  """Static-equilibrium robustness [N] of ``(m,)`` states, in float64, padded to few shapes."""
  import jax
  import capjax
  m = len(com)
  size = max(64, 1 << (m - 1).bit_length())  # powers of two: few jit compilations
  pad = lambda x: np.concatenate([x, np.repeat(x[:1], size - m, 0)])
  with jax.enable_x64(True):
    contacts = capjax.make_contacts(pad(points), pad(normals), MU)
    return np.asarray(capjax.static_equilibrium_robustness(pad(com), contacts, mass))[:m]


def sample_initial_states(scene: str, n: int, seed: int = 0, *, ddq_max: float = 10.0,
                          posture_noise: float = 0.3, workers: Optional[int] = None) -> InitialStates:
  """``n`` random initial states of scene ``scene`` (paper Sec. V-B; see the module doc).

  Args:
    scene: one of :data:`capjax.mjx.scenes.SCENES`.
    n: states to return.
    seed: the seed; the result depends only on ``(scene, n, seed, ddq_max, posture_noise)``.
    ddq_max: [rad/s^2] the joint deceleration of eq. (15).
    posture_noise: [rad] half-width of the uniform joint noise, times :data:`GROUP_NOISE` and
      ``clip(range / 2, 0.3, 1)`` per joint.
    workers: processes (default ``os.cpu_count()``); 1 runs in this process.

  Returns:
    :class:`InitialStates`; the acceptance rate and the rejection reasons are logged
    (``logging`` INFO), ``.acceptance`` has the rate.
  """
  if scene not in SCENES:
    raise ValueError(f"unknown scene {scene!r}; choose one of {SCENES}")
  if n < 1:
    raise ValueError(f"n must be positive, got {n}")
  workers = max(1, int(workers or os.cpu_count() or 1))
  t0 = time.perf_counter()
  mass = _sampler(scene).mass
  codes: List[np.ndarray] = []
  states: List[dict] = []  # candidates that passed every check, in chunk order
  accepted, next_chunk, pool = 0, 0, None
  try:
    while accepted < n:
      drawn = next_chunk * CHUNK
      rate = max(accepted / drawn, 0.05) if drawn else 0.5
      count = max(workers, math.ceil(1.1 * (n - accepted) / rate / CHUNK))
      if not drawn:
        count = min(count, 4 * workers)  # a pilot round measures the acceptance rate
      if drawn > 200 * n + 50 * CHUNK:
        raise RuntimeError(f"{scene}: only {accepted} of {drawn} candidates accepted")
      tasks = [(scene, int(seed), i, float(ddq_max), float(posture_noise))
               for i in range(next_chunk, next_chunk + count)]
      next_chunk += count
      if workers == 1 or count == 1:
        results = [_chunk(t) for t in tasks]
      else:
        if pool is None:
          pool = _pool(workers)
        results = pool.map(_chunk, tasks, chunksize=1)
      new = [st for _, sts in results for st in sts]
      if new:
        rob = _robustness(np.array([s["com"] for s in new]), np.array([s["points"] for s in new]),
                          np.array([s["normals"] for s in new]), mass)
      k = 0
      for c, _ in results:
        c = c.copy()
        for i in np.flatnonzero(c == _OK):
          new[k]["robustness"] = float(rob[k])
          if rob[k] > 0:
            states.append(new[k])
          else:
            c[i] = _STATIC
          k += 1
        codes.append(c)
      accepted = len(states)
  finally:
    if pool is not None:
      pool.close()
      pool.join()
  codes = np.concatenate(codes)
  attempts = int(np.flatnonzero(codes == _OK)[n - 1]) + 1  # up to the n-th accepted: worker-independent
  hist = np.bincount(codes[:attempts], minlength=len(REASONS))
  log.info("%s: %d of %d candidates accepted (%.1f%%) in %.1f s; rejected: %s", scene, n, attempts,
           100 * n / attempts, time.perf_counter() - t0,
           ", ".join(f"{REASONS[i]} {hist[i]}" for i in range(1, len(REASONS)) if hist[i]))
  states = states[:n]
  stack = lambda key: np.array([s[key] for s in states])
  return InitialStates(qpos=stack("qpos"), qvel=stack("qvel"), points=stack("points"), normals=stack("normals"),
                       com=stack("com"), com_vel=stack("com_vel"), max_scale=stack("max_scale"), scale=stack("scale"),
                       seed=int(seed), scene=scene, robustness=stack("robustness"), attempts=attempts)


def _pool(workers: int):
  # spawn, not fork: the caller may have started JAX's threads, which fork can deadlock; one
  # BLAS thread per worker (the matrices are tiny and the workers already fill the cores)
  saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
  os.environ.update({k: "1" for k in saved})
  try:
    return multiprocessing.get_context("spawn").Pool(workers)
  finally:
    for k, v in saved.items():
      if v is None:
        os.environ.pop(k, None)
      else:
        os.environ[k] = v


# --------------------------------------------------------------------------------------
# Files and command line.


def take_states(states: InitialStates, index) -> InitialStates:
  """The states ``index`` (a slice or integer indices) of ``states``; scalar fields are kept."""
  return type(states)(**{k: (v[index] if isinstance(v, np.ndarray) and v.ndim else v)
                         for k, v in states._asdict().items()})


def save_initial_states(path, states: InitialStates) -> None:
  """Writes ``states`` to ``path`` (``.npz``; folders are created)."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  fields = {k: v for k, v in states._asdict().items() if v is not None}
  fields["scene"] = np.array(states.scene)
  np.savez_compressed(path, **fields)  # float arrays of random states: about 0.7 of the plain size


def load_initial_states(path) -> InitialStates:
  """Reads what :func:`save_initial_states` wrote."""
  with np.load(path) as f:
    data = {k: f[k] for k in f.files}
  data["seed"] = int(data["seed"])
  data["scene"] = str(data["scene"])
  data["attempts"] = int(data.get("attempts", 0))
  return InitialStates(**data)


def _main(argv=None) -> None:
  """Samples initial states of the push-recovery test (paper Sec. V-B) and saves them."""
  import argparse
  parser = argparse.ArgumentParser(prog="python -m capjax.balance.sampling", description=_main.__doc__)
  parser.add_argument("--scene", default="flat", choices=SCENES + ("all",))
  parser.add_argument("--n", type=int, default=10000)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--ddq-max", type=float, default=10.0)
  parser.add_argument("--posture-noise", type=float, default=0.3)
  parser.add_argument("--workers", type=int, default=None)
  parser.add_argument("--out", default="out/initial_{scene}.npz",
                      help="output file; '{scene}' is replaced by the scene name")
  args = parser.parse_args(argv)
  logging.basicConfig(level=logging.INFO, format="%(message)s")
  # through the package module (not __main__), so that the spawned workers import it by name
  from capjax.balance import sampling
  for scene in SCENES if args.scene == "all" else (args.scene,):
    out = args.out.format(scene=scene)
    if args.scene == "all" and "{scene}" not in args.out:
      p = Path(out)
      out = str(p.with_name(f"{p.stem}_{scene}{p.suffix}"))
    st = sampling.sample_initial_states(scene, args.n, args.seed, ddq_max=args.ddq_max,
                                        posture_noise=args.posture_noise, workers=args.workers)
    sampling.save_initial_states(out, st)
    speed = np.linalg.norm(st.com_vel, axis=1)
    print(f"{scene}: {len(st.qpos)} states -> {out}; acceptance {100 * st.acceptance:.1f}%; "
          f"CoM speed [m/s] median {np.median(speed):.3f}, 90% {np.quantile(speed, 0.9):.3f}, "
          f"max {speed.max():.3f}")


if __name__ == "__main__":
  _main()
