"""A dense QP solver with a fixed iteration cap: ADMM in the form of OSQP.

Solves

    minimize    1/2 x' P x + q' x
    subject to  l <= A x <= u            (rows with l == u are equalities)

for one small dense problem (``n`` a few dozen); ``jax.vmap`` it for a batch.
The method is OSQP's (Stellato et al., *OSQP: an operator splitting solver
for quadratic programs*, Math. Prog. Comp. 2020): Ruiz equilibration, the
ADMM iteration on ``(x, z, y)`` with a per-row step ``rho`` (1e3 times larger
on equality rows), over-relaxation ``alpha``, adaptive ``rho`` with a new
Cholesky factorization at each check, and OSQP's certificates of primal
infeasibility. Everything runs in a ``while_loop`` capped at ``max_steps``, so
a batch under ``vmap`` costs at most that many iterations; failure is a value
(:class:`QPStatus`), never an exception.

Why our own and not a library: the controller needs a solver that runs
batched under ``jit`` / ``vmap`` on GPU with a fixed cap, warm-starts from the
previous control step, and reports infeasibility (the paper counts an
infeasible QP as a fall). OSQP's reference implementation is C (no ``vmap``);
``jaxopt`` (which had an OSQP port) is no longer maintained; ``qpax`` is an
interior-point method without warm starts. ADMM also suits the problem: its
one factorization per check serves many cheap iterations, and a warm start
from the last control step converges in a few.
"""

from __future__ import annotations

import enum
import functools
import math
from typing import NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp


class QPStatus(enum.IntEnum):
  """Outcome of :func:`solve_qp`."""

  #: Primal and dual residuals below ``eps_abs + eps_rel * scale`` (OSQP's test).
  SOLVED = 0
  #: A certificate ``dy`` with ``A' dy ~ 0`` and ``u' dy+ + l' dy- < 0`` was found.
  PRIMAL_INFEASIBLE = 1
  #: ``max_steps`` iterations without either; the iterate is returned anyway.
  MAX_STEPS = 2


class QPSolution(NamedTuple):
  """What :func:`solve_qp` returns (for one problem; batched under ``vmap``).

  Attributes:
    x: ``(n,)`` the primal solution.
    y: ``(m,)`` multipliers of ``l <= A x <= u`` (positive on active upper bounds).
    z: ``(m,)`` the ADMM copy of ``A x`` projected on ``[l, u]``.
    status: ``int32`` a :class:`QPStatus`.
    iterations: ``int32`` ADMM iterations done.
    primal_residual: ``||A x - z||_inf`` in the problem's units.
    dual_residual: ``||P x + q + A' y||_inf`` in the problem's units.
    rho: the step size at the end (a warm start can reuse it).
    polished: bool, ``x`` and ``y`` come from the polish step (exact on the
      guessed active set, and checked feasible and dual-consistent).
  """

  x: jax.Array
  y: jax.Array
  z: jax.Array
  status: jax.Array
  iterations: jax.Array
  primal_residual: jax.Array
  dual_residual: jax.Array
  rho: jax.Array
  polished: jax.Array


class QPSettings(NamedTuple):
  """Solver settings (static under ``jit``); OSQP's defaults except ``check_every``.

  ``check_every`` iterations run between two checks of the termination tests
  and of ``rho``'s adaptation; each check costs one Cholesky factorization.
  ``polish``: after ADMM stops, solve the equality-constrained QP of the active
  set its multipliers point to (OSQP Sec. 4), and keep that solution where it
  is feasible and its multipliers have the right signs; ADMM alone is only
  accurate to ``eps`` relative to the problem's scale, which matters when a
  large weight (the controller's CoM task) pushes on active constraints.
  Where the polish fails, ADMM goes on to a 10x smaller ``eps`` and polishes
  again, up to ``polish_stages`` times (all within ``max_steps``).
  ``polish_warm``: with a warm start, first polish on the warm start's active
  set, and stop there (0 iterations) where that succeeds (also without
  ``polish``). ``polish_updates``: active-set corrections after a failed
  polish (see :func:`_polish`). ``polish_bound_tol``: rows whose multiplier
  is zero but whose ``A x`` lies within this tolerance of a bound (relative to
  ``1 + max |A x|``, in the scaled problem) join the polish's first guess at
  that bound; 0 leaves the guess to the multipliers alone, as OSQP does. The
  controller's QPs need it: mid-run, many generators sit at 0 with
  multipliers of 1e-9 to 1e-7 against a largest one of 1 to 100 (the CoM
  task's); ADMM, converged relative to the largest terms, leaves them at
  zero, so a guess from the multipliers alone drops these bounds and its
  polish fails.
  """

  max_steps: int = 4000
  check_every: int = 25
  eps_abs: float = 1e-5
  eps_rel: float = 1e-5
  eps_pinf: float = 1e-4
  rho: float = 0.1
  sigma: float = 1e-6
  alpha: float = 1.6
  ruiz_iterations: int = 10
  equality_rho_factor: float = 1e3
  adaptive_rho_tolerance: float = 5.0
  polish: bool = True
  polish_delta: float = 1e-7
  polish_refine: int = 3
  polish_stages: int = 3
  polish_warm: bool = True
  polish_updates: int = 0
  polish_bound_tol: float = 0.0


class Scaled(NamedTuple):
  """A QP after :func:`ruiz`, with its scaling."""

  P: jax.Array
  q: jax.Array
  A: jax.Array
  l: jax.Array
  u: jax.Array
  D: jax.Array  # (n,) x = D x_scaled
  E: jax.Array  # (m,) rows scaled by E
  c: jax.Array  # cost scale


def ruiz(P, q, A, l, u, iterations):
  """Ruiz equilibration of the KKT matrix ``[[P, A'], [A, 0]]`` (OSQP, Alg. 2): the scaled problem.

  The scaled QP has ``P_s = c D P D``, ``q_s = c D q``, ``A_s = E A D``, bounds ``E l``, ``E u``; its
  solution ``x_s`` and multipliers ``y_s`` give ``x = D x_s`` and ``y = E y_s / c``.
  """
  n, m = P.shape[0], A.shape[0]
  D, E, c = jnp.ones(n, P.dtype), jnp.ones(m, P.dtype), jnp.ones((), P.dtype)
  guard = lambda v: jnp.where(v < 1e-4, 1.0, jnp.minimum(v, 1e4))
  for _ in range(iterations):
    Ps, As = c * D[:, None] * P * D[None, :], E[:, None] * A * D[None, :]
    col = jnp.maximum(jnp.max(jnp.abs(Ps), 0), jnp.max(jnp.abs(As), 0))
    row = jnp.max(jnp.abs(As), 1)
    D = D / jnp.sqrt(guard(col))
    E = E / jnp.sqrt(guard(row))
    Ps, qs = c * D[:, None] * P * D[None, :], c * D * q
    gamma = 1.0 / guard(jnp.maximum(jnp.mean(jnp.max(jnp.abs(Ps), 0)), jnp.max(jnp.abs(qs))))
    c = c * gamma
  return Scaled(P=c * D[:, None] * P * D[None, :], q=c * D * q, A=E[:, None] * A * D[None, :], l=E * l, u=E * u,
                 D=D, E=E, c=c)


class _State(NamedTuple):
  x: jax.Array
  z: jax.Array
  y: jax.Array
  rho: jax.Array  # scalar base step
  k: jax.Array
  status: jax.Array
  done: jax.Array
  r_prim: jax.Array
  r_dual: jax.Array


def _residuals(S, s: QPSettings, x, z, y, eps=1.0):
  """OSQP's termination test, in unscaled units, of the scaled problem ``S`` at ``(x, z, y)``.

  Returns ``(r_prim, r_dual, ok, scale_p, scale_d)``: the residuals, whether both are within ``eps`` times the
  tolerances, and the norms they are relative to.
  """
  Ax, Px, Aty = S.A @ x, S.P @ x, S.A.T @ y
  r_prim = jnp.max(jnp.abs((Ax - z) / S.E))
  r_dual = jnp.max(jnp.abs((Px + S.q + Aty) / S.D)) / S.c
  scale_p = jnp.maximum(jnp.max(jnp.abs(Ax / S.E)), jnp.max(jnp.abs(z / S.E)))
  scale_d = jnp.maximum(jnp.maximum(jnp.max(jnp.abs(Px / S.D)), jnp.max(jnp.abs(Aty / S.D))),
                        jnp.max(jnp.abs(S.q / S.D))) / S.c
  ok = (r_prim <= eps * (s.eps_abs + s.eps_rel * scale_p)) & (r_dual <= eps * (s.eps_abs + s.eps_rel * scale_d))
  return r_prim, r_dual, ok, scale_p, scale_d


def _admm_block(S, s: QPSettings, rho_w, l, u, st: "_State", eps) -> "_State":
  """``s.check_every`` ADMM iterations on the scaled problem ``S`` from ``st``, then the termination tests.

  ``rho_w`` ``(m,)``: each row's factor on ``rho`` (equality rows are stiffer); ``l``, ``u`` ``(m,)``: the
  unscaled bounds, for the infeasibility certificate. Returns the new state with its status and adapted rho.
  """
  eye = jnp.eye(S.P.shape[0], dtype=S.P.dtype)
  rho_v = st.rho * rho_w
  K = S.P + s.sigma * eye + S.A.T @ (rho_v[:, None] * S.A)
  # The explicit inverse, once per block, so that the iterations are
  # matrix-vector products; K is well conditioned (sigma and rho regularize
  # it), unlike the polish's matrix.
  K_inv = jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(K), True), eye)
  solve = lambda b: K_inv @ b

  def it(_, c):
    x, z, y, y_prev = c
    x_t = solve(s.sigma * x - S.q + S.A.T @ (rho_v * z - y))
    z_t = S.A @ x_t
    x_n = s.alpha * x_t + (1 - s.alpha) * x
    z_r = s.alpha * z_t + (1 - s.alpha) * z
    z_n = jnp.clip(z_r + y / rho_v, S.l, S.u)
    y_n = y + rho_v * (z_r - z_n)
    return x_n, z_n, y_n, y

  x, z, y, y_prev = jax.lax.fori_loop(0, s.check_every, it, (st.x, st.z, st.y, st.y))
  r_prim, r_dual, ok, scale_p, scale_d = _residuals(S, s, x, z, y, eps)
  # Primal infeasibility (OSQP Sec. 3.4), on the last change of y, unscaled.
  dy = (y - y_prev) * S.E
  ndy = jnp.max(jnp.abs(dy))
  At_dy = jnp.max(jnp.abs((S.A.T @ (y - y_prev)) / S.D))
  bound = jnp.sum(u * jnp.maximum(dy, 0.0) + l * jnp.minimum(dy, 0.0))
  pinf = (ndy > 0) & (At_dy <= s.eps_pinf * ndy) & (bound <= -s.eps_pinf * ndy)
  status = jnp.where(ok, QPStatus.SOLVED, jnp.where(pinf, QPStatus.PRIMAL_INFEASIBLE, QPStatus.MAX_STEPS))
  # Adaptive rho (OSQP Sec. 5.2): balance the normalized residuals.
  ratio = jnp.sqrt((r_prim / jnp.maximum(scale_p, 1e-12)) / jnp.maximum(r_dual / jnp.maximum(scale_d, 1e-12), 1e-12))
  ratio = jnp.where(jnp.isfinite(ratio) & (ratio > 0), ratio, 1.0)
  rho_new = jnp.clip(st.rho * ratio, 1e-6, 1e6)
  change = (ratio > s.adaptive_rho_tolerance) | (ratio < 1.0 / s.adaptive_rho_tolerance)
  return _State(x=x, z=z, y=y, rho=jnp.where(change, rho_new, st.rho), k=st.k + s.check_every,
                status=status.astype(jnp.int32), done=ok | pinf, r_prim=r_prim, r_dual=r_dual)


def solve_qp(P, q, A, l, u, *, settings: QPSettings = QPSettings(), init: Optional[QPSolution] = None) -> QPSolution:
  """Solves one dense QP; see the module docstring. ``vmap`` for a batch.

  Args:
    P: ``(n, n)`` symmetric positive semidefinite cost matrix.
    q: ``(n,)`` linear cost.
    A: ``(m, n)`` constraint matrix.
    l, u: ``(m,)`` bounds, finite (use a large number for "no bound"); ``l <= u``.
    settings: :class:`QPSettings`.
    init: a previous :class:`QPSolution` of a nearby problem (same shapes) to
      warm-start from: its ``x``, ``y`` and ``rho``.

  Returns:
    :class:`QPSolution`, in the problem's (unscaled) units.
  """
  s = settings
  dt = P.dtype
  n, m = P.shape[0], A.shape[0]
  S = ruiz(P, q, A, l, u, s.ruiz_iterations)
  is_eq = (u - l) <= 1e-9 * (1.0 + jnp.abs(u))
  rho_w = jnp.where(is_eq, s.equality_rho_factor, 1.0)
  if init is None:
    x0, y0, rho0 = jnp.zeros(n, dt), jnp.zeros(m, dt), jnp.asarray(s.rho, dt)
  else:
    x0, y0, rho0 = init.x / S.D, init.y * S.c / S.E, jnp.asarray(init.rho, dt)
  z0 = jnp.clip(S.A @ x0, S.l, S.u)
  residuals = functools.partial(_residuals, S, s)
  block = functools.partial(_admm_block, S, s, rho_w, l, u)

  st0 = _State(x=x0, z=z0, y=y0, rho=rho0, k=jnp.zeros((), jnp.int32), status=jnp.int32(QPStatus.MAX_STEPS),
               done=jnp.zeros((), bool), r_prim=jnp.full((), jnp.inf, dt), r_dual=jnp.full((), jnp.inf, dt))
  # Without polish: one ADMM run to eps. With it: polish after each run, and
  # where the guessed active set was wrong, go on with a 10x tighter eps.
  polished = jnp.zeros((), bool)
  x, y, r_prim, r_dual, status = st0.x, st0.y, st0.r_prim, st0.r_dual, st0.status
  if s.polish_warm and init is not None:
    # A control loop's active set rarely changes from one step to the next:
    # the warm start's own active set, polished, often solves the QP outright.
    xp, yp, polished = _polish(S, is_eq, x0, y0, s)
    rp, rd, _, _, _ = residuals(xp, jnp.clip(S.A @ xp, S.l, S.u), yp)
    x, y = jnp.where(polished, xp, x), jnp.where(polished, yp, y)
    r_prim, r_dual = jnp.where(polished, rp, r_prim), jnp.where(polished, rd, r_dual)
    status = jnp.where(polished, QPStatus.SOLVED, status).astype(jnp.int32)
    st0 = st0._replace(done=polished)
  for stage in range(s.polish_stages if s.polish else 1):
    eps = 10.0 ** -stage
    st = jax.lax.while_loop(lambda c: ~c.done & (c.k < s.max_steps), lambda c: block(c, eps), st0)
    if s.polish:
      xp, yp, ok = _polish(S, is_eq, st.x, st.y, s)
      ok = ok & (st.status == QPStatus.SOLVED)
      rp, rd, _, _, _ = residuals(xp, jnp.clip(S.A @ xp, S.l, S.u), yp)
    else:
      xp, yp, rp, rd, ok = st.x, st.y, st.r_prim, st.r_dual, jnp.zeros((), bool)
    # Lanes polished at an earlier stage were done (their ADMM state did not move).
    new = ok & ~polished
    keep = polished
    x = jnp.where(new, xp, jnp.where(keep, x, st.x))
    y = jnp.where(new, yp, jnp.where(keep, y, st.y))
    r_prim = jnp.where(new, rp, jnp.where(keep, r_prim, st.r_prim))
    r_dual = jnp.where(new, rd, jnp.where(keep, r_dual, st.r_dual))
    status = jnp.where(keep, status, st.status)
    polished = polished | new
    # The next stage runs only where ADMM converged but the polish failed.
    st0 = st._replace(done=polished | (st.status == QPStatus.PRIMAL_INFEASIBLE))
  z = jnp.clip(S.A @ x, S.l, S.u)
  return QPSolution(x=x * S.D, y=y * S.E / S.c, z=z / S.E, status=status, iterations=st.k,
                    primal_residual=r_prim, dual_residual=r_dual, rho=st.rho, polished=polished)


def solve_qp_batch(P, q, A, l, u, *, settings: QPSettings = QPSettings(), init: Optional[QPSolution] = None,
                   stages: Sequence[Tuple[int, float]] = ((50, 1.0), (450, 0.125)),
                   active: Optional[jax.Array] = None) -> QPSolution:
  """Solves a batch of QPs (leading axis ``B`` on every argument), hard ones apart.

  Under ``vmap`` every lane waits for the slowest, and in a batch of controller
  QPs a few percent need hundreds of iterations (near-infeasible ones) while
  most need none (the warm start's active set solves them). So the solve runs
  in ``stages`` of ``(iterations, fraction)``: the first runs every lane for
  up to its ``iterations`` (polishing only its warm start); each later one
  gathers the lanes not yet polished (with ``settings.polish``; else the
  lanes at ``MAX_STEPS``) into a batch of ``ceil(fraction * B)``, continues them from
  where they stopped (warm start: ``x``, ``y``, ``rho``) for up to its
  ``iterations``, and scatters them back; in rounds if more lanes remain than
  fit. The cost then follows the number of hard lanes, and every lane gets
  the full budget ``sum(iterations)`` (``settings.max_steps`` is ignored).
  When the first stage has 0 iterations (a control loop's plan), it polishes
  the warm start without ``settings.polish_updates``; the lanes it fails
  get the updates in a gathered round of the second stage's size, and the
  second stage starts their ADMM without polishing the warm start again.
  Each lane still gets what one warm-started :func:`solve_qp` with the same
  budget gives it.

  Args:
    P, q, A, l, u: ``(B, ...)`` as in :func:`solve_qp`.
    settings: :class:`QPSettings`; init: a batched :class:`QPSolution` or None.
    stages: ``(iterations, fraction)`` pairs; the first fraction must be 1.
    active: ``(B,)`` bool, lanes worth the later stages (default all): ended
      trials padding a batch only take the first.

  Returns:
    The batched :class:`QPSolution`; ``iterations`` summed over the stages.
  """
  B = P.shape[0]
  if stages[0][1] != 1.0:
    raise ValueError("the first stage must take every lane (fraction 1)")
  solve = lambda st, w: jax.vmap(lambda P, q, A, l, u, w: solve_qp(P, q, A, l, u, settings=st, init=w))
  active = jnp.ones(B, bool) if active is None else active
  # The first stage polishes only the warm start: a lane its ADMM leaves
  # unpolished is polished at the start of the next stage, among few lanes.
  first = settings._replace(max_steps=int(stages[0][0]), polish=settings.polish and len(stages) == 1)
  # With no ADMM in the first stage, its lanes are polished on the warm
  # start's active set alone, and only the lanes it fails get the active-set
  # updates, gathered: every lane paying for them under vmap cost 3 polishes a
  # step instead of 1. The lanes those fail too go to ADMM without polishing
  # that same warm start again.
  gathered = len(stages) > 1 and stages[0][0] == 0 and init is not None
  if gathered:
    first = first._replace(polish_updates=0)
  plan = [(stages[1][1], settings._replace(max_steps=0, polish=False))] if gathered and settings.polish_updates else []
  plan += [(f, settings._replace(max_steps=int(it), polish_warm=settings.polish_warm and not (gathered and k == 1)))
           for k, (it, f) in enumerate(stages[1:], 1)]  # (fraction, settings) of each gathered stage
  sol = solve(first, init)(P, q, A, l, u, init)  # init None: an empty pytree, vmapped as such
  for fraction, st in plan:
    cap = max(1, min(B, math.ceil(fraction * B)))

    def round_(c, st=st, cap=cap):
      sol, todo, r = c
      idx = jnp.nonzero(todo, size=cap, fill_value=B)[0]  # B: an empty slot, dropped on scatter
      g = jnp.minimum(idx, B - 1)
      take = lambda x: x[g]
      sub = solve(st, sol)(take(P), take(q), take(A), take(l), take(u), jax.tree_util.tree_map(take, sol))
      sub = sub._replace(iterations=sub.iterations + sol.iterations[g])
      sol = jax.tree_util.tree_map(lambda a, b: a.at[idx].set(b, mode="drop"), sol, sub)
      return sol, todo.at[idx].set(False, mode="drop"), r + 1

    todo = active & ~sol.polished & (sol.status != QPStatus.PRIMAL_INFEASIBLE)
    if not settings.polish:
      todo = todo & (sol.status == QPStatus.MAX_STEPS)
    rounds = math.ceil(B / cap)
    sol, _, _ = jax.lax.while_loop(lambda c, rounds=rounds: jnp.any(c[1]) & (c[2] < rounds), round_,
                                   (sol, todo, jnp.zeros((), jnp.int32)))
  return sol


def _polish(S: Scaled, is_eq, x, y, s: QPSettings):
  """OSQP's polish, in the scaled problem: ``(x, y, ok)``.

  Rows whose multiplier is clearly nonzero (or equalities) are taken as active
  at the bound the sign names; the rest are dropped (their ``y`` is 0). The
  KKT system of that guess,

      [[P, A_a'], [A_a, 0]] [x; y_a] = [-q; b_a],

  is solved through its regularized form with ``-delta I`` in the (2, 2) block,
  whose Schur complement ``H = P + delta I + A_a' A_a / delta`` is ``n x n``
  and positive definite (one Cholesky factorization, where the full system
  would need an LU of ``n + m``), plus a few steps of iterative refinement
  against the exact system. ``ok`` if the result is feasible and its
  multipliers keep their signs: then it satisfies the QP's KKT conditions.
  Where it is not, up to ``polish_updates`` rounds of a primal-dual active-set
  update follow (add the violated rows, drop the rows whose multiplier has
  the wrong sign, solve again), keeping the first result that is ``ok``.
  """
  n = S.P.shape[0]
  d = s.polish_delta
  eye = jnp.eye(n, dtype=S.P.dtype)
  tol_y = 1e-7 * jnp.maximum(1.0, jnp.max(jnp.abs(y)))

  def solve_active(hi, lo):
    act = hi | lo
    b = jnp.where(act, jnp.where(hi, S.u, S.l), 0.0)
    Am = S.A * act[:, None]
    H = S.P + d * eye + (Am.T @ Am) / d
    # Triangular solves, not an explicit inverse as in ADMM: H is far too
    # ill-conditioned (1 / delta) for inv(H) @ b to reach round-off.
    L = jnp.linalg.cholesky(H)

    def solve(rx, ry):  # the regularized system for a right-hand side (rx, ry)
      dx = jax.scipy.linalg.cho_solve((L, True), rx + Am.T @ ry / d)
      return dx, (Am @ dx - ry) / d

    xp, yp = solve(-S.q, b)
    for _ in range(s.polish_refine):
      dx, dy = solve(-S.q - S.P @ xp - Am.T @ yp, b - Am @ xp)
      xp, yp = xp + dx, yp + dy
    yp = jnp.where(act, yp, 0.0)
    Ax = S.A @ xp
    scale = 1e-9 * (1.0 + jnp.max(jnp.abs(Ax)))
    over, under = Ax > S.u + scale, Ax < S.l - scale
    wrong = ~is_eq & ((hi & (yp < -tol_y)) | (lo & (yp > tol_y)))
    finite = jnp.all(jnp.isfinite(xp)) & jnp.all(jnp.isfinite(yp))
    ok = ~jnp.any(over | under) & ~jnp.any(wrong) & finite
    # The next guess: violated rows join at the bound they cross, wrong-signed ones leave.
    return xp, yp, ok, (hi & ~wrong) | over | is_eq, (lo & ~wrong) | under

  hi = is_eq | (y > tol_y)
  lo = ~is_eq & (y < -tol_y)
  if s.polish_bound_tol > 0:
    Ax = S.A @ x
    near = s.polish_bound_tol * (1.0 + jnp.max(jnp.abs(Ax)))
    to_u, to_l = jnp.abs(Ax - S.u), jnp.abs(Ax - S.l)
    free = ~is_eq & (jnp.abs(y) <= tol_y)
    hi = hi | (free & (to_u <= near) & (to_u <= to_l))
    lo = lo | (free & (to_l <= near) & (to_l < to_u))
  xp, yp, ok, hi, lo = solve_active(hi, lo)
  for _ in range(s.polish_updates):
    xn, yn, okn, hi_n, lo_n = solve_active(hi, lo & ~hi)
    xp, yp = jnp.where(ok, xp, xn), jnp.where(ok, yp, yn)
    hi, lo = jnp.where(ok, hi, hi_n), jnp.where(ok, lo, lo_n)
    ok = ok | okn
  return xp, yp, ok


def qp_cost(P, q, x):
  """``1/2 x' P x + q' x``."""
  return 0.5 * x @ (P @ x) + q @ x
