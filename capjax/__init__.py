"""capjax: batched, differentiable zero-step capturability in JAX."""

# First: XLA reads its CPU options when JAX starts a backend (capjax/_cpu_flags.py).
from capjax import _cpu_flags  # noqa: F401  isort: skip
from capjax import baselines, metrics, scenarios
from capjax.baselines import (capture_point, capture_point_margin, convex_hull, polygon_signed_distance,
                              static_equilibrium_robustness, support_polygon)
from capjax.batching import capturability_chunked
from capjax.capturability import capturability
from capjax.cones import concat_contacts, generators, rectangle_contacts, wrench_matrix
from capjax.sharding import label_sharded
from capjax.types import (CentroidalState, Config, Contacts, Polygon, PolygonStatus, Result, Status,
                          make_contacts)

__all__ = [
    "capturability",
    "capturability_chunked",
    "label_sharded",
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
    "Contacts",
    "Result",
    "Status",
    "make_contacts",
    "rectangle_contacts",
    "concat_contacts",
    "generators",
    "wrench_matrix",
]
