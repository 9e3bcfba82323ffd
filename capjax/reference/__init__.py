"""Independent float64 reference implementation (oracle) of zero-step capturability.

numpy + scipy (HiGHS LPs) only; shares no code with the JAX engine.  See
:mod:`capjax.reference.core` for conventions, units and tolerances, and
:mod:`capjax.reference.baselines` for the capture-point baselines (capture
point, convex-hull margin, support polygon, static-equilibrium robustness).
"""

from .baselines import (
    reference_capture_point,
    reference_convex_hull_margin,
    reference_polygon_signed_distance,
    reference_robustness,
    reference_static_region_contains,
    reference_support_polygon,
)
from .core import (
    STATUSES,
    ReferenceResult,
    integrate_lds,
    reference_capturability,
    reference_generators,
    reference_static_equilibrium,
)

__all__ = [
    "STATUSES",
    "ReferenceResult",
    "integrate_lds",
    "reference_capturability",
    "reference_capture_point",
    "reference_convex_hull_margin",
    "reference_generators",
    "reference_polygon_signed_distance",
    "reference_robustness",
    "reference_static_equilibrium",
    "reference_static_region_contains",
    "reference_support_polygon",
]
