"""Estimators: the linear bases (ADALINE, quadratic), EMRAN and batch-fitted RBF networks, their families."""

from pathlib import Path as _Path

from sfdia import _jitcache

# the scheme's compiled step inlines these kernels: one cache stamp for both packages
_here = _Path(__file__).resolve().parent
_jitcache.check([_here, _here.parent / "scheme"], "sfdia_nets_scheme_sources.sha256")

from sfdia.nets.estimator import EmranConfig, HybridEstimator  # noqa: E402

__all__ = ["EmranConfig", "HybridEstimator"]
