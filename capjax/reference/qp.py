"""Reference QP solver for checking :mod:`capjax.balance.qp`: Clarabel, float64, on CPU.

Clarabel (an interior-point conic solver, maintained by the Oxford control
group) is independent of our ADMM: different method, different code, run to
tight tolerances. It is a test-only dependency (the ``dev`` extra).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class ReferenceQP(NamedTuple):
  """Clarabel's answer: ``x (n,)``, ``cost``, ``status`` ("solved" / "infeasible" / other text)."""

  x: np.ndarray
  cost: float
  status: str


def reference_qp(P, q, A, l, u, tol: float = 1e-10, free_above: float = np.inf) -> ReferenceQP:
  """Solves ``min 1/2 x'Px + q'x s.t. l <= Ax <= u`` (rows with ``l == u`` are equalities).

  A bound of magnitude ``free_above`` or more is left out (an interior-point
  method stalls on the huge finite bounds that stand for "no bound" elsewhere).
  """
  import clarabel
  import scipy.sparse as sp

  P, q, A, l, u = (np.asarray(v, np.float64) for v in (P, q, A, l, u))
  eq = u - l <= 1e-12 * (1.0 + np.abs(u))
  Ae, be = A[eq], u[eq]
  hi = ~eq & (u < free_above)
  lo = ~eq & (l > -free_above)
  # Clarabel's form: A x + s = b, s in cones; l <= A x <= u as A x + s = u and -A x + s = -l, s >= 0.
  Ac = sp.csc_matrix(np.vstack([Ae, A[hi], -A[lo]]))
  bc = np.concatenate([be, u[hi], -l[lo]])
  cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(hi.sum() + lo.sum()))]
  s = clarabel.DefaultSettings()
  s.verbose = False
  s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = tol
  s.max_iter = 400
  sol = clarabel.DefaultSolver(sp.csc_matrix(np.triu(0.5 * (P + P.T))), q, Ac, bc, cones, s).solve()
  status = str(sol.status)
  text = "solved" if status in ("Solved", "AlmostSolved") else (
      "infeasible" if "PrimalInfeasible" in status else status)
  x = np.asarray(sol.x)
  return ReferenceQP(x=x, cost=float(0.5 * x @ P @ x + q @ x), status=text)
