"""What one push-recovery experiment is: its settings, its stage timings and its dataset's keys.

:class:`Settings` (JSON-serializable) defines an experiment, :class:`Timing`
holds the wall-clock seconds of its stages and :class:`Experiment` is what
:func:`capjax.mjx.experiment.run_experiment` returns; :data:`ARRAY_DOCS` gives
the shape, unit and meaning of every array of the dataset (``n`` rollouts,
``T`` records, ``K`` contact slots); :data:`PREDICTORS` and
:data:`PREDICTOR_TITLES` name the margins compared.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict, Tuple

import numpy as np

#: Names of the three margins compared (the summary's keys), in table order.
PREDICTORS = ("capjax", "cp_convex_hull", "cp_support_polygon")

#: Legend titles of :data:`PREDICTORS`.
PREDICTOR_TITLES = {"capjax": "capjax", "cp_convex_hull": "CP convex hull",
                    "cp_support_polygon": "CP support polygon", "speed_margin": "speed margin"}

# ---------------------------------------------------------------------------
# Settings and results
# ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Settings:
  """Everything that defines one experiment (JSON-serializable).

  Attributes:
    scene: one of :data:`capjax.mjx.SCENES`.
    n_rollouts: number of pushes.
    push_range: ``(min, max)`` CoM speed right after the push [m/s]; drawn uniformly,
      then shrunk where a joint would exceed its velocity limit.
    duration: simulated time after the push [s].
    seed: PRNG seed of the pushes (the same seed gives the same pushes whatever ``batch``).
    record_every: record (and label) one state every this many steps of 2 ms.
    batch: rollouts per compiled call (the last call is padded).
    max_contacts: contact capacity ``K`` of the labelled states.
    baselines: capture-point margins at ``"all"`` records, the ``"push"`` record, or ``"none"``.
    slide_limit, min_base_height, height_drop, settle_speed: see
      :func:`capjax.mjx.rollout.label_rollout`.
  """

  scene: str = "flat"
  n_rollouts: int = 300
  push_range: Tuple[float, float] = (0.0, 1.5)
  duration: float = 1.5
  seed: int = 0
  record_every: int = 5
  batch: int = 100
  max_contacts: int = 12
  baselines: str = "all"
  slide_limit: float = 0.1
  min_base_height: float = 0.5
  height_drop: float = 0.1
  settle_speed: float = 0.01


@dataclasses.dataclass
class Timing:
  """Wall-clock seconds of one experiment's stages (each call timed to ``block_until_ready``).

  ``*_first`` is the first batch (compilation included), ``*_rest`` the sum over
  the other batches; the rates in :func:`summarize` use the rest (or the first
  batch when there is only one).
  """

  setup: float = 0.0
  sim_first: float = 0.0
  sim_rest: float = 0.0
  engine_first: float = 0.0
  engine_rest: float = 0.0
  baselines_first: float = 0.0
  baselines_rest: float = 0.0
  n_batches: int = 0
  total: float = 0.0


@dataclasses.dataclass
class Experiment:
  """What :func:`run_experiment` returns.

  Attributes:
    settings: the :class:`Settings`.
    arrays: the labelled dataset, NumPy arrays, documented in :data:`ARRAY_DOCS`.
    summary: :func:`summarize`'s dict (JSON-serializable).
    timing: the :class:`Timing`.
  """

  settings: Settings
  arrays: Dict[str, np.ndarray]
  summary: Dict[str, Any]
  timing: Timing


#: Every key of :attr:`Experiment.arrays` (and of ``labels.npz``): shape, unit, meaning.
#: ``n`` rollouts, ``T`` records, ``K`` contact slots.
ARRAY_DOCS = {
    "time": "(T,) time of each record after the push [s]; record 0 is the pushed start.",
    "qvel0": "(n, nv) the pushed generalized velocity (MuJoCo's qvel) of each rollout.",
    "push_speed": "(n,) CoM speed right after the push [m/s].",
    "com": "(n, T, 3) CoM position [m].",
    "com_vel": "(n, T, 3) CoM velocity [m/s].",
    "mass": "(n, T) robot mass [kg].",
    "points": "(n, T, K, 3) active robot-environment contact points [m] (inactive slots 0).",
    "normals": "(n, T, K, 3) contact normals, from the environment into the robot.",
    "mu": "(n, T, K) friction coefficients.",
    "mask": "(n, T, K) bool: the slot holds an active contact.",
    "n_dropped": "(n, T) active contacts beyond the capacity K (not seen by the engine).",
    "base_height": "(n, T) height of the pelvis [m].",
    "slide": "(n, T) largest displacement of the start's contact points [m].",
    "speed": "(n, T) norm of the generalized velocity qvel (m/s and rad/s mixed, the paper's ||v||).",
    "margin": "(n, T) capjax margin: >= 0 capturable [m/s^2], <= 0 not [m/s] (see capjax.Result).",
    "capturable": "(n, T) bool, capjax's verdict.",
    "status": "(n, T) int, capjax.Status code of each state.",
    "cp_margin_convex_hull": "(n, T) capture point's signed distance to the contacts' convex hull [m], "
                             "positive inside; nan where not computed.",
    "cp_margin_support_polygon": "(n, T) capture point's signed distance to the support polygon [m], "
                                 "positive inside; nan where not computed.",
    "speed_margin": "(n,) capjax.speed_margin at the push (record 0) [m/s]: >= 0 capturable (how much faster along "
                    "the CoM velocity), < 0 not (how much slower); only where add_speed_margin ran.",
    "fell": "(n,) bool, the simulated outcome: a start contact point slid > slide_limit, or the pelvis "
            "went below min_base_height, or the simulation diverged, at some record.",
    "fall_time": "(n,) time of the first fallen record [s], inf without a fall.",
    "fall_cause": "(n,) int8 bits: 1 slide, 2 base height, 4 diverged (at the fall record); 0 no fall.",
    "settled": "(n,) bool: no fall and ||qvel|| < settle_speed at the last record (the paper's stop test).",
    "capturable_at_push": "(n,) bool, capjax's verdict at record 0.",
    "lead_time": "(n,) how long before the fall capjax's margin went and stayed <= 0 [s] (nan: no fall; "
                 "0: not warning at the fall).",
    "height_lead_time": "(n,) the same for the CoM-height heuristic (CoM > height_drop below its start) [s].",
    "cp_lead_time_convex_hull": "(n,) the same for cp_margin_convex_hull <= 0 [s] (baselines='all' only).",
    "cp_lead_time_support_polygon": "(n,) the same for cp_margin_support_polygon <= 0 [s] (baselines='all' only).",
}
