"""capjax: batched, differentiable zero-step capturability in JAX."""

from capjax import baselines, metrics, scenarios
from capjax._cpu_flags import configure_cpu
from capjax.baselines import (capture_point, capture_point_margin, convex_hull, polygon_signed_distance,
                              static_equilibrium_robustness, support_polygon)
from capjax.batching import capturability_chunked
from capjax.capturability import capturability
from capjax.execution import Execution
from capjax.cones import concat_contacts, generators, rectangle_contacts, wrench_matrix
from capjax.sharding import label_sharded
from capjax.speed_margin import speed_margin
from capjax.types import (CentroidalState, Config, Contacts, Polygon, PolygonStatus, Result, Status,
                          make_contacts)

__all__ = [
    "capturability",
    "capturability_chunked",
    "speed_margin",
    "label_sharded",
    "configure_cpu",
    "scenarios",
    "baselines",
    "metrics",
    "capture_point",
    "capture_point_margin",
    "convex_hull",
    "support_polygon",
    "polygon_signed_distance",
    "static_equilibrium_robustness",
    "Polygon",
    "PolygonStatus",
    "CentroidalState",
    "Config",
    "Execution",
    "Contacts",
    "Result",
    "Status",
    "make_contacts",
    "rectangle_contacts",
    "concat_contacts",
    "generators",
    "wrench_matrix",
]
