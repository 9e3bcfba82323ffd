"""The controller's QP by a dual active-set method: DAQP, called from JAX on the host.

Solves the same problem as :func:`capjax.balance.qp.solve_qp`,

    minimize    1/2 x' P x + q' x
    subject to  l <= A x <= u            (rows with l == u are equalities)

for a batch of small dense QPs, exactly (to round-off) where ADMM is accurate
only to its tolerance: an active-set method ends on the KKT point of its final
working set, or on a certificate of infeasibility. The steps:

1. Ruiz equilibration (:func:`capjax.balance.qp.ruiz`, the same as ADMM's),
   of each QP or, with ``scale``, a scaling given (a trial's first QP's):
   the controller's ``P`` has a condition number near 1e14 (the base's 2e-8
   weight), which an active-set method's factorizations do not survive
   unscaled. Scaled, they need no regularization (``regularization`` adds
   ``r I`` to the scaled ``P``, 0 by default).
2. Rows of ``A`` that bound one unknown (``bounds``, a static layout such as
   :func:`capjax.balance.controller.bound_layout`) become simple bounds, which
   DAQP handles without a row of its factorization.
3. The working set starts from the warm start's nonzero multipliers (a
   control loop's active set changes little from one step to the next);
   where that start fails (a working set no longer independent, a cycle, the
   iteration cap), the QP is solved again from the equalities alone.
4. DAQP runs on the host through :func:`jax.pure_callback`, on a pool of
   threads (it releases the GIL), one QP at a time; the result returns to
   the device unscaled, with its residuals.

Why a library here: DAQP (Arnstrom, Bemporad & Axehill, *A dual active-set
solver for embedded quadratic programming using recursive LDL^T updates*,
IEEE TAC 2022; MIT licence, wheels on the package index) is a maintained C
solver made for problems of this size, exact where our ADMM stops at its
tolerance or its iteration budget, and several times faster per control
step on the CPU (``docs/benchmarks_balance.md``). Its cost is the host round
trip: on a GPU the QPs would travel to the host every control step, so there
:func:`capjax.balance.qp.solve_qp_batch` (ADMM, on the device) remains an
option; a GPU machine's host cores can also run the trials on the CPU.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from capjax.balance import qp as qp_lib
from capjax.balance.qp import QPSolution, QPStatus

#: DAQP's exit flags (``daqp/include/constants.h``).
_OPTIMAL, _SOFT_OPTIMAL, _INFEASIBLE = 1, 2, -1
#: DAQP's constraint senses: bit 0 active, bit 1 active at the lower bound, bit 2 immutable.
_ACTIVE, _LOWER, _EQUALITY = 1, 2, 5
#: DAQP's infinity: a bound at or past it is no bound.
_INF = 1e30


class ActiveSetSettings(NamedTuple):
  """Settings of :func:`solve_batch` (static under ``jit``).

  Attributes:
    regularization: added to the scaled ``P``'s diagonal (see the module docstring).
    ruiz_iterations: equilibration passes (:func:`capjax.balance.qp.ruiz`).
    iter_limit: DAQP's cap on working-set changes per QP.
    primal_tol, dual_tol: DAQP's feasibility tolerances, in the scaled problem.
    warm_tol: a warm start's multiplier joins the first working set where it
      exceeds this, relative to ``max(1, max |y|)`` in the scaled problem.
    threads: host threads for one batch (``None``: ``os.cpu_count()``).
  """

  regularization: float = 0.0
  ruiz_iterations: int = 10
  iter_limit: int = 1000
  primal_tol: float = 1e-6
  dual_tol: float = 1e-12
  warm_tol: float = 0.0
  threads: Optional[int] = None


class Scaling(NamedTuple):
  """A batch of Ruiz scalings (:func:`capjax.balance.qp.ruiz`): ``x = D x_s``, rows times ``E``, cost times ``c``.

  Attributes:
    D: ``(B, n)``; E: ``(B, m)``; c: ``(B,)``; all positive.
  """

  D: jax.Array
  E: jax.Array
  c: jax.Array


def scaling(P, q, A, l, u, iterations: int = ActiveSetSettings().ruiz_iterations) -> Scaling:
  """The Ruiz scaling of each QP of a batch (arguments as :func:`solve_batch`'s)."""
  S = jax.vmap(lambda *a: qp_lib.ruiz(*a, iterations))(P, q, A, l, u)
  return Scaling(D=S.D, E=S.E, c=S.c)


def _apply(P, q, A, l, u, s: Scaling) -> qp_lib.Scaled:
  D, E, c = s.D, s.E, s.c[:, None]
  return qp_lib.Scaled(P=c[:, :, None] * D[:, :, None] * P * D[:, None, :], q=c * D * q,
                       A=E[:, :, None] * A * D[:, None, :], l=E * l, u=E * u, D=D, E=E, c=s.c)


class BoundLayout(NamedTuple):
  """Which rows of ``A`` bound a single unknown: row ``rows[k]`` is ``a x[cols[k]]`` with ``a > 0``.

  Static numpy arrays of equal length; every ``cols`` entry appears once.
  """

  rows: np.ndarray
  cols: np.ndarray


def _layout(bounds: Optional[BoundLayout], m: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
  rows = np.zeros(0, int) if bounds is None else np.asarray(bounds.rows, int)
  cols = np.zeros(0, int) if bounds is None else np.asarray(bounds.cols, int)
  if rows.shape != cols.shape or len(set(cols.tolist())) != cols.size or len(set(rows.tolist())) != rows.size:
    raise ValueError("bounds: rows and cols must be of one length, each entry once")
  general = np.setdiff1d(np.arange(m), rows)
  return rows, cols, general


def solve_batch(P, q, A, l, u, *, init: Optional[QPSolution] = None, active=None,
                bounds: Optional[BoundLayout] = None, scale: Optional[Scaling] = None,
                settings: ActiveSetSettings = ActiveSetSettings()) -> QPSolution:
  """Solves a batch of QPs (leading axis ``B``) with DAQP; jit-safe, failure is a status.

  Args:
    P: ``(B, n, n)`` symmetric positive semidefinite; q: ``(B, n)``.
    A: ``(B, m, n)``; l, u: ``(B, m)`` finite bounds with ``l <= u``.
    init: a batched :class:`~capjax.balance.qp.QPSolution` of nearby problems: its
      ``y`` picks the first working set (``None``: the equalities alone).
    active: ``(B,)`` bool, lanes to solve; the others return ``init`` (or zeros) unchanged.
    bounds: the rows of ``A`` that are simple bounds (see :class:`BoundLayout`).
    scale: the :class:`Scaling` to solve in (``None``: each QP's own, :func:`scaling`). The
      equilibration costs more than a warm-started solve, and the scaling of a
      trial's first QP serves its later ones (their matrices change slowly).
    settings: :class:`ActiveSetSettings`.

  Returns:
    :class:`~capjax.balance.qp.QPSolution` in the problem's units: ``status``
    ``SOLVED`` (a KKT point of the regularized problem), ``PRIMAL_INFEASIBLE``
    (DAQP's certificate) or ``MAX_STEPS`` (any other exit, or a non-finite
    input); ``iterations`` the working-set changes; ``polished`` where solved;
    ``rho`` carried over from ``init``.
  """
  B, m, n = A.shape
  dt = P.dtype
  rows, cols, general = _layout(bounds, m)
  S = _apply(P, q, A, l, u, scaling(P, q, A, l, u, settings.ruiz_iterations) if scale is None else scale)
  is_eq = (u - l) <= 1e-9 * (1.0 + jnp.abs(u))
  H = S.P + settings.regularization * jnp.eye(n, dtype=dt)
  # Simple bounds: row r reads a x_c with a = A_rc > 0 after scaling (E, D > 0).
  a = S.A[:, rows, cols]
  lb = jnp.full((B, n), -_INF, dt).at[:, cols].set(S.l[:, rows] / a)
  ub = jnp.full((B, n), _INF, dt).at[:, cols].set(S.u[:, rows] / a)
  b_lo = jnp.concatenate([lb, S.l[:, general]], 1)
  b_hi = jnp.concatenate([ub, S.u[:, general]], 1)
  eq_all = jnp.concatenate([jnp.zeros((B, n), bool).at[:, cols].set(is_eq[:, rows]), is_eq[:, general]], 1)
  if init is None:
    w = jnp.zeros((B, n + general.size), dt)
  else:
    ys = init.y * S.c[:, None] / S.E  # the scaled problem's multipliers
    w = jnp.concatenate([jnp.zeros((B, n), dt).at[:, cols].set(ys[:, rows] * a), ys[:, general]], 1)
  tol = settings.warm_tol * jnp.maximum(1.0, jnp.max(jnp.abs(w), 1, keepdims=True))
  sense = jnp.where(eq_all, _EQUALITY, jnp.where(w > tol, _ACTIVE, jnp.where(w < -tol, _ACTIVE | _LOWER, 0)))
  live = jnp.ones(B, bool) if active is None else active
  finite = (jnp.all(jnp.isfinite(H), (1, 2)) & jnp.all(jnp.isfinite(S.q), 1) & jnp.all(jnp.isfinite(S.A), (1, 2))
            & jnp.all(jnp.isfinite(b_lo), 1) & jnp.all(jnp.isfinite(b_hi), 1))
  todo = live & finite
  # DAQP computes in float64 whatever the trials' dtype; the host copy converts.
  shapes = (jax.ShapeDtypeStruct((B, n), dt), jax.ShapeDtypeStruct((B, n + general.size), dt),
            jax.ShapeDtypeStruct((B,), jnp.int32), jax.ShapeDtypeStruct((B,), jnp.int32))
  host = functools.partial(_solve_host, settings=settings, dtype=np.dtype(dt))
  xs, lam, flag, iters = jax.pure_callback(host, shapes, H, S.q, S.A[:, general], b_hi, b_lo,
                                           sense.astype(jnp.int32), todo, vmap_method="sequential")
  # Back to A's rows and the problem's units: a bound's multiplier is a times its row's.
  ys = jnp.zeros((B, m), dt).at[:, general].set(lam[:, n:]).at[:, rows].set(lam[:, cols] / a)
  x = xs * S.D
  y = ys * S.E / S.c[:, None]
  status = jnp.where(flag == _INFEASIBLE, QPStatus.PRIMAL_INFEASIBLE,
                     jnp.where((flag == _OPTIMAL) | (flag == _SOFT_OPTIMAL), QPStatus.SOLVED, QPStatus.MAX_STEPS))
  Ax = jnp.einsum("bmn,bn->bm", A, x)
  r_prim = jnp.max(jnp.maximum(jnp.maximum(Ax - u, l - Ax), 0.0), 1)
  r_dual = jnp.max(jnp.abs(jnp.einsum("bij,bj->bi", P, x) + q + jnp.einsum("bmn,bm->bn", A, y)), 1)
  sol = QPSolution(x=x, y=y, z=jnp.clip(Ax, l, u), status=status.astype(jnp.int32), iterations=iters,
                   primal_residual=r_prim, dual_residual=r_dual,
                   rho=jnp.zeros(B, dt) if init is None else init.rho, polished=status == QPStatus.SOLVED)
  # Lanes not solved keep ``init`` (or zeros); one with a non-finite input is live but unsolved:
  # a status, never a NaN.
  old = init if init is not None else jax.tree_util.tree_map(jnp.zeros_like, sol)
  sol = jax.tree_util.tree_map(lambda a_, b_: jnp.where(todo.reshape((B,) + (1,) * (a_.ndim - 1)), a_, b_), sol, old)
  bad = live & ~finite
  return sol._replace(status=jnp.where(bad, QPStatus.MAX_STEPS, sol.status).astype(jnp.int32))


@functools.lru_cache(maxsize=None)
def _pool(threads: int) -> ThreadPoolExecutor:
  # One pool per thread count for the process's life: starting threads every control step would cost more
  # than a step's QPs on a small batch.
  return ThreadPoolExecutor(threads, thread_name_prefix="capjax-daqp")


def _solve_host(H, f, A, bu, bl, sense, todo, *, settings: ActiveSetSettings, dtype):
  """The callback: DAQP on each lane of ``todo``; ``(x, lam, exit flag, iterations)`` as numpy arrays."""
  import daqp

  H, f, A, bu, bl = (np.array(v, np.float64, order="C") for v in (H, f, A, bu, bl))
  sense = np.array(sense, np.int32, order="C")
  B, n = f.shape
  x = np.zeros((B, n))
  lam = np.zeros(bu.shape)
  flag = np.zeros(B, np.int32)
  iters = np.zeros(B, np.int32)
  opts = dict(iter_limit=settings.iter_limit, primal_tol=settings.primal_tol, dual_tol=settings.dual_tol)
  cold = np.where(sense == _EQUALITY, _EQUALITY, 0).astype(np.int32)

  def one(i):
    r = daqp.solve(H[i], f[i], A[i], bu[i], bl[i], sense[i], **opts)
    tries = r[3]["iterations"]
    if r[2] not in (_OPTIMAL, _SOFT_OPTIMAL, _INFEASIBLE) and np.any(sense[i] != cold[i]):
      r = daqp.solve(H[i], f[i], A[i], bu[i], bl[i], cold[i].copy(), **opts)
      tries += r[3]["iterations"]
    x[i], lam[i], flag[i], iters[i] = r[0], r[3]["lam"], r[2], tries

  lanes = np.flatnonzero(np.asarray(todo))
  threads = settings.threads or os.cpu_count() or 1
  if threads == 1 or lanes.size < 2:
    for i in lanes:
      one(i)
  else:
    # Contiguous slices of lanes, one task per thread: DAQP releases the GIL inside its solve.
    list(_pool(threads).map(lambda part: [one(i) for i in part], np.array_split(lanes, threads)))
  return x.astype(dtype), lam.astype(dtype), flag, iters
