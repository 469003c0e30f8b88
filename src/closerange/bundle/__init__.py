"""Simultaneous adjustment of many images: the Schur-complement solver, datums, camera models, statistics."""
from .bal import BALResult, SnavelyModel, solve_bal
from .datum import Datum, change_datum, projective, s_transformation, similarity
from .general import DLTCameras, MetricCameras, general_bundle, projective_start
from .metric import DatumType, MetricModel, MetricNetwork, MetricResult, metric_bundle
from .solver import BundleResult, Control, Fictitious, Observations, Options, solve
from .stats import ResidualStatistics, data_snooping, residual_statistics

__all__ = [
    "solve", "Observations", "Control", "Fictitious", "Options", "BundleResult",
    "Datum", "projective", "similarity", "s_transformation", "change_datum",
    "DLTCameras", "MetricCameras", "general_bundle", "projective_start",
    "DatumType", "MetricNetwork", "MetricModel", "MetricResult", "metric_bundle",
    "SnavelyModel", "BALResult", "solve_bal",
    "ResidualStatistics", "residual_statistics", "data_snooping",
]
