"""Estimators: ADALINE (least squares) + EMRAN RBF network, compiled kernels and thin classes."""

from sfdia.nets.estimator import EmranConfig, HybridEstimator

__all__ = ["EmranConfig", "HybridEstimator"]
