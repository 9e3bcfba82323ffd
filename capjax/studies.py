"""Gradient-based studies on the capturability margin: pushes and contact placement.

Three questions, each answered batched and under ``jit`` with fixed iteration
caps (a failure is a status value, never an exception):

1. :func:`max_push`: the largest CoM-velocity change ``s`` along a unit
   direction ``d`` that keeps a state capturable, by a safeguarded Newton
   iteration on the margin; :func:`bisection` is the gradient-free reference.
2. :func:`worst_push`: the smallest velocity change, over all 3-D directions,
   that makes a state not capturable (multi-start optax on the sphere, with the
   derivative of :func:`max_push`'s answer from the implicit function theorem).
3. :func:`optimize_contact`: moves one contact (a hand on a wall) with optax
   to maximize the mean margin over a fixed set of pushed states;
   :func:`grid_search_contact` checks it without gradients.

:mod:`capjax._push_search` holds study 1 (its module docstring explains the
margin along a push and the search's guards), :mod:`capjax._push_eval` the
engine evaluation and flat batches it shares with study 2,
:mod:`capjax._worst_push` study 2 and :mod:`capjax._contact_placement` study
3; this module is the public entry point.
"""

from __future__ import annotations

from capjax._contact_placement import (ContactResult, GridResult, HandOnWall, contact_objective, grid_search_contact,
                                       hand_contacts, hand_on_wall, optimize_contact)
from capjax._push_search import PushResult, PushStatus, bisection, max_push
from capjax._worst_push import WorstPushResult, circle_directions, fibonacci_sphere, push_sensitivity, worst_push

__all__ = [
    "PushStatus",
    "PushResult",
    "max_push",
    "bisection",
    "push_sensitivity",
    "fibonacci_sphere",
    "circle_directions",
    "WorstPushResult",
    "worst_push",
    "HandOnWall",
    "hand_on_wall",
    "hand_contacts",
    "contact_objective",
    "ContactResult",
    "optimize_contact",
    "GridResult",
    "grid_search_contact",
]
