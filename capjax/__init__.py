"""capjax: batched, differentiable zero-step capturability in JAX."""

from capjax import scenarios
from capjax.batching import capturability_chunked
from capjax.capturability import capturability
from capjax.cones import concat_contacts, generators, rectangle_contacts, wrench_matrix
from capjax.types import CentroidalState, Config, Contacts, Result, Status, make_contacts

__all__ = [
    "capturability",
    "capturability_chunked",
    "scenarios",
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
