"""Simultaneous adjustment of many images: the Schur-complement solver, datums, camera models."""
from .datum import Datum, projective, s_transformation, similarity
from .general import DLTCameras, MetricCameras, general_bundle, projective_start
from .solver import BundleResult, Control, Fictitious, Observations, Options, solve

__all__ = [
    "solve", "Observations", "Control", "Fictitious", "Options", "BundleResult",
    "Datum", "projective", "similarity", "s_transformation",
    "DLTCameras", "MetricCameras", "general_bundle", "projective_start",
]
