"""MuJoCo / MJX bridge: the built-in humanoid, its scenes, and MJX data -> centroidal states.

This subpackage is the only part of capjax that imports mujoco; ``import capjax``
does not import it. Parts:

* :mod:`capjax.mjx.scenes`: :data:`SCENES`, :func:`load_scene` (MJCF files in
  ``capjax/assets``) and the joint velocity limits;
* :mod:`capjax.mjx.bridge`: :func:`centroidal_state` (pure JAX, jit / vmap safe);
* :mod:`capjax.mjx.rollout`: push-recovery rollouts labelled by the engine.
"""

from __future__ import annotations

from capjax import _quiet_mjx  # noqa: F401  (first: MJX without Warp's import messages)

from capjax.mjx.bridge import (DEFAULT_MARGIN, centroidal_state, com_state, extract_contacts, robot_bodies,
                               robot_geoms, root_body)
from capjax.mjx.rollout import label_rollout, make_rollout, pd_controller, sample_pushes
from capjax.mjx.scenes import (EXPECTED_CONTACTS, JOINT_VELOCITY_LIMITS, SCENES, humanoid_path,
                               joint_velocity_limits, load_scene, scene_path)

__all__ = [
    "SCENES",
    "EXPECTED_CONTACTS",
    "JOINT_VELOCITY_LIMITS",
    "load_scene",
    "scene_path",
    "humanoid_path",
    "joint_velocity_limits",
    "centroidal_state",
    "com_state",
    "extract_contacts",
    "robot_bodies",
    "robot_geoms",
    "root_body",
    "DEFAULT_MARGIN",
    "label_rollout",
    "make_rollout",
    "pd_controller",
    "sample_pushes",
]
