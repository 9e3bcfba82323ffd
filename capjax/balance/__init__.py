"""The paper's balance controller and experiment (Sec. V, App. D): the ground truth for fall prediction.

* :mod:`capjax.balance.active_set`: the controller's QP by DAQP's dual active-set
  method on the host (exact; the default, ``Settings.qp_solver``).
* :mod:`capjax.balance.qp`: a dense QP solver with a fixed iteration cap (OSQP's
  ADMM, with polish and infeasibility certificates), batched under ``vmap`` on the device.
* :mod:`capjax.balance.controller`: task-space inverse dynamics as one QP per
  control step (App. D), its three variants (Sec. V-A) and the analysis variants
  (Sec. V-D), the dynamics terms from MJX.
* :mod:`capjax.balance.simulate`: closed-loop trials on the controller's
  rigid-contact dynamics; recovered / infeasible / slipped / timeout.
* :mod:`capjax.balance.sampling`: pushed initial states (Sec. V-B).
* :mod:`capjax.balance.experiment`: labels, ground truth, ROC curves (Fig. 4).
"""

from capjax import _quiet_mjx  # noqa: F401  (first: MJX without Warp's import messages)
from capjax.balance.controller import ANALYSIS_VARIANTS, VARIANTS, Gains, Robot, Variant, make_robot
from capjax.balance.qp import QPSettings, QPSolution, QPStatus, solve_qp
from capjax.balance.simulate import (GroundTruth, Outcome, Program, Settings, Trials, best_of_variants, com_paths,
                                     make_program, run_trials, run_variants)

__all__ = [
    "ANALYSIS_VARIANTS", "VARIANTS", "Gains", "Robot", "Variant", "make_robot",
    "QPSettings", "QPSolution", "QPStatus", "solve_qp",
    "GroundTruth", "Outcome", "Program", "Settings", "Trials", "best_of_variants", "com_paths", "make_program",
    "run_trials", "run_variants",
]
