"""Independent float64 reference implementation (oracle) of zero-step capturability.

numpy + scipy (HiGHS LPs) only; shares no code with the JAX engine.  See
:mod:`capjax.reference.core` for conventions, units and tolerances.
"""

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
    "reference_generators",
    "reference_static_equilibrium",
]
